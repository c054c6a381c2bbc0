//! One full-stack run: the devices and the world started, the unchanged robot program
//! (`rollator_robot::start`) started against them, the user arming it, the scenario played
//! from the instant it is armed, then the program's own shutdown (unless a `program` fault
//! stopped or killed it during the run: then the world goes on to the end without it, or with
//! the shutdown it runs); everything recorded in a [`RunRecord`].
//!
//! On the in-process bus ([`BusChoice::Virtual`]) call [`run`] on a current-thread runtime
//! with a paused clock: the program's control loop is then a task on that clock
//! (`ControlLoop::VirtualTime`) and the whole run is in virtual time. On SocketCAN the clock
//! runs in real time and the program's control loop is its real control thread.
//!
//! A scenario with a CPU hog (`host` / `cpu_hog`) runs in real time on the in-process bus,
//! on the two runtimes of [`crate::host::HostSetup`] (the emulated hardware and the world
//! away from the hog at SCHED_FIFO, the program beside it), with the program's real-time
//! control thread: [`run_blocking`] sets that up.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use rollator_robot::{
    BusPort, ControlLoop, LaserPort, Platform, RobotConfig, RobotError, RunningRobot, SafetyState,
    Side, StartupError, StatusDocument, StopKind,
};
use rollator_runtime::{CycleRecord, RuntimeState};
use rollator_sim::{PolicyChoice, Scenario};
use rollator_time::{Clock, TokioClock};
use tokio::sync::broadcast::error::RecvError;

use crate::devices::{DeviceBus, DeviceOptions, Devices, DevicesError};
use crate::inject::{Injector, ProgramEnd, needs_virtual_bus};
use crate::report::{BusRecord, CycleObservation, RunRecord, SafetyMark, StreamIds};
use crate::setup::{BaseConfig, BusChoice, SetupError, laser_rate_hz, robot_config};
use crate::tap::BusTap;
use crate::world::{World, WorldSetup};

/// How a run is made.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The buses.
    pub bus: BusChoice,
    /// A directory for the laser's pty link (it is `laser.device`).
    pub runtime_dir: PathBuf,
    /// How the devices are built (the seed and the laser's rate are the scenario's).
    pub devices: DeviceOptions,
    /// Where progress goes: the scenario time reached, about every half second of it.
    pub progress: Option<fn(&Progress)>,
    /// Where the program's flight recorder writes its recordings (a simulation's belong with
    /// its outputs, not in the robot's `/var/lib/rollator`); `None` keeps the configuration's.
    pub recordings_dir: Option<PathBuf>,
}

/// How far a run is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// The policy running.
    pub policy: PolicyChoice,
    /// Scenario seconds reached (0 while the robot starts and is armed).
    pub scenario_s: f64,
    /// The scenario's length.
    pub duration_s: f64,
    /// The safety state now.
    pub state: SafetyState,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The configuration for the simulated robot is refused.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// The emulated devices could not be started.
    #[error("starting the emulated devices: {0}")]
    Devices(#[from] DevicesError),
    /// A listener on a bus could not be opened.
    #[error("listening on the {bus}: {source}")]
    Tap {
        /// Which bus.
        bus: String,
        /// The socket's error.
        #[source]
        source: rollator_can::SocketCanError,
    },
    /// The robot program did not start.
    #[error("the robot program did not start: {}", rollator_robot::error_chain(.0))]
    Startup(#[source] Box<StartupError>),
    /// The robot was not armed in time by the user's grip.
    #[error(
        "the robot was not armed within {waited:?} of the user gripping the handles (safety state {state}{}; ready: {readiness})",
        fault.as_ref().map_or(String::new(), |f| format!(": {f}"))
    )]
    NotArmed {
        /// The fault that kept it from arming, if one did.
        fault: Option<String>,
        /// How long the user held on.
        waited: Duration,
        /// The safety state then.
        state: SafetyState,
        /// Which arming conditions held.
        readiness: String,
    },
    /// A `[[fault]]` of the scenario cannot be carried out on SocketCAN.
    #[error(
        "fault[{index}] ({label}): a babbling node needs the in-process bus (vcan has no arbitration, so a babbler there starves nobody); run it with --bus virtual"
    )]
    FaultNeedsVirtualBus {
        /// The entry's index.
        index: usize,
        /// The fault.
        label: String,
    },
    /// The socket that puts a bus fault's error frames on a SocketCAN interface could not be
    /// opened.
    #[error("cannot open the socket for the scenario's bus-fault error frames: {0}")]
    FaultReporter(#[source] rollator_can::SocketCanError),
    /// A scenario fault could not be carried out (its error frame was not sent).
    #[error("a scenario fault was not carried out: {0}")]
    FaultNotCarriedOut(String),
    /// The async runtime could not be made.
    #[error("cannot make the async runtime: {0}")]
    Runtime(#[source] std::io::Error),
    /// The runtimes of a CPU hog run could not be made (SCHED_FIFO refused, no such CPU).
    #[error(transparent)]
    Host(#[from] crate::host::HostError),
    /// The program's start-up or shutdown task on its own runtime panicked.
    #[error("the robot program's task on its runtime failed: {0}")]
    ProgramTask(String),
    /// The program's shutdown failed.
    #[error("the robot program's shutdown failed: {}", rollator_robot::error_chain(.0))]
    Shutdown(#[source] Box<RobotError>),
}

/// CPU time of this process so far (user and system).
pub fn process_cpu_time() -> Duration {
    // SAFETY: getrusage writes one rusage into the pointed-to, zero-initialised struct.
    let usage = unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut usage);
        usage
    };
    let tv = |t: libc::timeval| Duration::new(t.tv_sec as u64, t.tv_usec as u32 * 1000);
    tv(usage.ru_utime) + tv(usage.ru_stime)
}

fn observation(record: &CycleRecord) -> CycleObservation {
    CycleObservation {
        cycle: record.cycle,
        start: record.scheduled + record.lateness,
        lateness: record.lateness,
        execution: record.execution,
        overrun: record.overrun,
        handle_stamp: record.handle_stamp,
        input: record.input,
        report: record.report,
        stopping: record.report.stop.is_some()
            || matches!(
                record.state,
                RuntimeState::Stopping(_) | RuntimeState::Latched(_)
            ),
    }
}

fn fault_text(doc: &StatusDocument) -> Option<String> {
    doc.safety.fault.as_ref().map(|f| f.message.clone())
}

/// A drive's quick-stop deceleration (0x6085, also its fault reaction's ramp) as the robot
/// feels it, m/s^2.
fn quick_stop_deceleration(devices: &Devices, side: Side) -> f64 {
    devices.drive(side).with_core(|core| {
        let counts = core
            .dictionary()
            .get_i64(rollator_canopen::ObjectAddress::new(0x6085, 0))
            .unwrap_or(0) as f64;
        counts / core.params().motor.counts_per_second_for_wheel_speed(1.0)
    })
}

/// The program's platform for the devices' buses; `realtime`: its control loop is its
/// real-time thread even on the in-process bus (a run with a CPU hog).
fn platform(devices: &Devices, bus: &BusChoice, realtime: bool) -> Platform {
    let port = |b: &DeviceBus| match b {
        DeviceBus::Virtual(bus) => BusPort::Virtual(bus.clone()),
        DeviceBus::SocketCan(_) => BusPort::SocketCan,
    };
    Platform {
        drive_bus: port(devices.drive_bus()),
        sensor_bus: port(devices.sensor_bus()),
        laser: LaserPort::Device,
        control_loop: match bus {
            BusChoice::Virtual if !realtime => ControlLoop::VirtualTime,
            _ => ControlLoop::Realtime,
        },
    }
}

/// Where a run with a CPU hog puts the program (see [`crate::host`]).
#[derive(Debug, Clone)]
struct HostContext {
    /// The program's runtime.
    program: tokio::runtime::Handle,
    hog_cpus: Vec<usize>,
    hardware_cpus: Vec<usize>,
    program_scheduling: rollator_robot::async_runtime::AsyncScheduling,
}

/// Whether the scenario has a CPU hog (it then runs in real time, see the module docs).
pub fn has_cpu_hog(scenario: &Scenario) -> bool {
    scenario
        .faults()
        .iter()
        .any(|f| matches!(f.kind, rollator_sim::FaultKind::CpuHog { .. }))
}

/// Runs `scenario` under `policy` on the full stack (see the module docs), every part on the
/// calling runtime.
pub async fn run(
    scenario: &Scenario,
    base: &BaseConfig,
    policy: PolicyChoice,
    options: &RunOptions,
) -> Result<RunRecord, RunError> {
    run_on(scenario, base, policy, options, None).await
}

/// Runs `future` on the program's runtime when there is one, else here.
async fn on_program<F>(host: Option<&HostContext>, future: F) -> Result<F::Output, RunError>
where
    F: std::future::Future + Send + 'static,
    F::Output: Send + 'static,
{
    match host {
        Some(host) => host
            .program
            .spawn(future)
            .await
            .map_err(|e| RunError::ProgramTask(e.to_string())),
        None => Ok(future.await),
    }
}

async fn run_on(
    scenario: &Scenario,
    base: &BaseConfig,
    policy: PolicyChoice,
    options: &RunOptions,
    host: Option<HostContext>,
) -> Result<RunRecord, RunError> {
    let wall = Instant::now();
    let cpu = process_cpu_time();
    let link = options
        .runtime_dir
        .join(format!("{}-{}-laser", scenario.name, policy.name()));
    let mut config = robot_config(base, scenario, policy, &options.bus, &link)?;
    if let Some(dir) = &options.recordings_dir {
        config.recorder.directory = dir.clone();
    }
    if let Some(host) = &host {
        // The control thread as on the robot: SCHED_FIFO at its priority (refused, not run
        // without, when not permitted), on the hog's CPU when the hog has one.
        config.control_thread.allow_non_realtime = false;
        if let [cpu] = host.hog_cpus[..] {
            config.control_thread.cpu = Some(cpu);
        }
    }
    let faults = scenario.faults();
    if options.bus != BusChoice::Virtual
        && let Some((index, fault)) = faults
            .iter()
            .enumerate()
            .find(|(_, f)| needs_virtual_bus(&f.kind))
    {
        return Err(RunError::FaultNeedsVirtualBus {
            index,
            label: fault.kind.label(),
        });
    }
    let mut injector = Injector::new(faults);
    if let Some(host) = &host {
        injector.hog_cpus = host.hog_cpus.clone();
    }
    let mut device_options = options.devices.clone();
    device_options.seed = scenario.seed;
    device_options.laser_rate_hz = Some(laser_rate_hz(scenario));
    device_options.settle_pty_writes = options.bus == BusChoice::Virtual && host.is_none();

    let world = World::new(WorldSetup::new(scenario, &config));
    let devices = Devices::start(&config, &device_options, world.laser_view())?;
    injector
        .open_error_reporters(&devices)
        .map_err(RunError::FaultReporter)?;
    let started = TokioClock.now();
    let world = world.spawn(&devices);
    let tap = |name: &str, bus: &DeviceBus, bitrate| {
        BusTap::start(name, bus, bitrate).map_err(|source| RunError::Tap {
            bus: name.to_string(),
            source,
        })
    };
    let mut taps = vec![tap(
        "drive bus",
        devices.drive_bus(),
        config.buses.drives.bitrate,
    )?];
    let shared_bus = config.buses.drives.transport == config.buses.sensors.transport
        && config.buses.drives.interface == config.buses.sensors.interface;
    if !shared_bus {
        taps.push(tap(
            "sensor bus",
            devices.sensor_bus(),
            config.buses.sensors.bitrate,
        )?);
    }
    // The devices are powered before the program starts, as on the robot.
    tokio::time::sleep(Duration::from_millis(100)).await;

    let robot = on_program(
        host.as_ref(),
        rollator_robot::start(
            config.clone(),
            platform(&devices, &options.bus, host.is_some()),
        ),
    )
    .await?
    .map_err(|e| RunError::Startup(Box::new(e)))?;
    let mut records = robot.cycle_records();
    let recordings = robot.recorder().map(|r| r.status());
    let mut status = robot.status();
    // A `program` fault (SIGTERM, SIGKILL) takes it out of here.
    let mut robot = Some(robot);
    let mut records_open = true;
    let mut status_open = true;
    let mut program = ProgramWatch::default();
    let mut record = Recorder::default();
    record.status(&status.borrow_and_update(), TokioClock.now());
    // The robot is up and disarmed: the user takes hold of the handles.
    world.startup_complete();
    let gripped = TokioClock.now();
    let arm_timeout = Duration::from_secs_f64(scenario.full_stack.arm_timeout_s());
    let duration = Duration::from_secs_f64(scenario.duration_s);
    let mut next_progress = Duration::ZERO;
    loop {
        let now = TokioClock.now();
        if let Some(armed) = record.armed_at
            && now >= armed + duration
        {
            break;
        }
        if let Some(armed) = record.armed_at {
            if robot.is_some() && injector.program_step_due(armed, now) {
                program.before_injection(&devices, &config);
            }
            injector.apply_due(armed, now, &devices, &world, &mut robot);
            if injector.program_end.is_some() && !program.seen {
                program.after_injection(&devices).await;
            }
        }
        let next_fault = record
            .armed_at
            .and_then(|armed| injector.next_due(armed))
            .unwrap_or(now + Duration::from_millis(50));
        if record.armed_at.is_none() && now >= gripped + arm_timeout {
            let doc = status.borrow().clone();
            if let Some(robot) = robot.take() {
                let _ = on_program(host.as_ref(), robot_down(robot)).await;
            }
            return Err(RunError::NotArmed {
                fault: fault_text(&doc),
                waited: arm_timeout,
                state: doc.safety.state,
                readiness: format!("{:?}", doc.safety.readiness),
            });
        }
        tokio::select! {
            received = records.recv(), if records_open => match received {
                Ok(r) => record.cycles.push(observation(&r)),
                Err(RecvError::Lagged(n)) => record.lost += n,
                // The program is gone (stopped or killed by a `program` fault: the world goes
                // on); otherwise the run is over.
                Err(RecvError::Closed) if injector.program_end.is_some() => records_open = false,
                Err(RecvError::Closed) => break,
            },
            changed = status.changed(), if status_open => {
                if changed.is_err() {
                    if injector.program_end.is_some() {
                        status_open = false;
                        continue;
                    }
                    break;
                }
                let now = TokioClock.now();
                let doc = status.borrow_and_update().clone();
                if record.status(&doc, now) {
                    world.armed(now);
                    record.gaps_at_arming = Some(doc.devices.jr3.map(|j| j.counter_gaps));
                }
            }
            () = tokio::time::sleep_until(tokio::time::Instant::from_std(
                next_fault.min(now + Duration::from_millis(50)),
            )) => {}
        }
        if let (Some(progress), Some(armed)) = (options.progress, record.armed_at) {
            let reached = TokioClock.now().saturating_duration_since(armed);
            if reached >= next_progress {
                next_progress = reached + Duration::from_millis(500);
                progress(&Progress {
                    policy,
                    scenario_s: reached.as_secs_f64(),
                    duration_s: scenario.duration_s,
                    state: record.state,
                });
            }
        }
    }
    injector.stop();
    let ended = TokioClock.now();
    let drive_states = Side::BOTH.map(|side| devices.drive(side).power_state());
    let doc = status.borrow().clone();
    let gaps = |doc: &StatusDocument| doc.devices.jr3.map(|j| j.counter_gaps);
    let (at_arming, at_end) = (record.gaps_at_arming.unwrap_or([0; 2]), gaps(&doc));
    let jr3_counter_gaps = [0, 1].map(|i| at_end[i].saturating_sub(at_arming[i]));
    // The program hands its records over every few milliseconds: wait for the scenario's last.
    let drained = tokio::time::timeout(Duration::from_millis(200), async {
        while records_open && record.cycles.last().is_none_or(|c| c.start < ended) {
            match records.recv().await {
                Ok(r) => record.cycles.push(observation(&r)),
                Err(RecvError::Lagged(n)) => record.lost += n,
                Err(RecvError::Closed) => break,
            }
        }
    })
    .await;
    if drained.is_err() {
        tracing::warn!("the program's last cycle records did not arrive");
    }
    let shutdown = match robot.take() {
        Some(robot) => on_program(host.as_ref(), robot.shutdown()).await?.map(Some),
        None => Ok(None),
    };
    // A SIGTERM's shutdown: its report (it is bounded by the stop timeout and a few seconds).
    let terminated = match injector.terminated.take() {
        Some(task) => match task.await {
            Ok(Ok(report)) => Some(report),
            Ok(Err(error)) => {
                tracing::warn!(error = %rollator_robot::error_chain(&error), "the SIGTERM's shutdown failed");
                None
            }
            Err(error) => {
                tracing::warn!(error = %error, "the SIGTERM's shutdown did not finish");
                None
            }
        },
        None => None,
    };
    let program_end = injector
        .program_end
        .map(|(at, killed)| program.end(at, killed, terminated, &devices, &taps, &config));
    world.stop();
    let laser = devices.laser().stats();
    let quick_stop_mps2 = Side::BOTH.map(|side| quick_stop_deceleration(&devices, side));
    let buses = taps
        .iter()
        .map(|t| BusRecord {
            name: t.name().to_string(),
            bitrate: t.bitrate(),
            frames: t.frames(),
            tap_errors: t.receive_errors(),
        })
        .collect();
    drop(devices);
    shutdown.map_err(|e| RunError::Shutdown(Box::new(e)))?;
    if let Some(problem) = injector.report_error.take() {
        return Err(RunError::FaultNotCarriedOut(problem));
    }
    Ok(RunRecord {
        scenario: scenario.clone(),
        policy,
        period: config.control_period(),
        started,
        armed_at: record.armed_at,
        ended,
        cycles: record.cycles,
        cycles_lost: record.lost,
        timeline: world.timeline(),
        safety: record
            .marks
            .into_iter()
            .map(|(at, state, fault, stop)| SafetyMark {
                at,
                t_s: match record.armed_at {
                    Some(armed) if at >= armed => (at - armed).as_secs_f64(),
                    Some(armed) => -(armed - at).as_secs_f64(),
                    None => (at - started).as_secs_f64(),
                },
                state,
                fault,
                stop,
            })
            .collect(),
        faults: std::mem::take(&mut injector.injected),
        program_end,
        host: host.map(|h| crate::report::HostRecord {
            hog_cpus: h.hog_cpus,
            hardware_cpus: h.hardware_cpus,
            hog_spans: injector.hog_spans.clone(),
            hog_error: injector.hog_error.clone(),
            hog_cpu: injector.hog_cpu,
            control_thread: (config.control_thread.cpu, config.control_thread.priority),
            program_scheduling: h.program_scheduling,
        }),
        recordings: recordings
            .map(|r| r.borrow().written.clone())
            .unwrap_or_default(),
        quick_stop_mps2,
        drive_states,
        buses,
        ids: stream_ids(&config),
        jr3_counter_gaps,
        laser_scans_dropped: laser.scans_dropped,
        laser_scans_sent: laser.scans_sent,
        wall: wall.elapsed(),
        cpu: process_cpu_time().saturating_sub(cpu),
    })
}

/// [`run`] on a runtime of its own, made for `options.bus` (a current-thread runtime on a
/// paused clock for the in-process bus, a two-thread real-time one for SocketCAN), blocking
/// the calling thread until the run is over. Runs on separate threads are independent.
///
/// A scenario with a CPU hog runs in real time on the two runtimes of
/// [`crate::host::HostSetup`]: the run itself, the emulated hardware and the world on the
/// one away from the hog, the program on the other.
pub fn run_blocking(
    scenario: &Scenario,
    base: &BaseConfig,
    policy: PolicyChoice,
    options: &RunOptions,
) -> Result<RunRecord, RunError> {
    if has_cpu_hog(scenario) {
        let cpu = scenario.faults().iter().find_map(|f| match f.kind {
            rollator_sim::FaultKind::CpuHog { cpu, .. } => cpu,
            _ => None,
        });
        let setup = crate::host::HostSetup::new(
            crate::host::hog_cpus(cpu, base.config.control_thread.cpu)?,
            &base.config,
        )?;
        let context = HostContext {
            program: setup.program.handle().clone(),
            hog_cpus: setup.hog_cpus.clone(),
            hardware_cpus: setup.hardware_cpus.clone(),
            program_scheduling: setup.program_scheduling,
        };
        let (scenario, base, options) = (scenario.clone(), base.clone(), options.clone());
        // The run's own loop (injection, the records) is on a worker of the hardware's
        // runtime too, out of the hog's way: not on the calling thread.
        let task = setup
            .hardware
            .spawn(async move { run_on(&scenario, &base, policy, &options, Some(context)).await });
        let result = setup
            .hardware
            .block_on(task)
            .map_err(|e| RunError::ProgramTask(format!("the run's task: {e}")))?;
        setup.program.shutdown_timeout(Duration::from_secs(2));
        setup.hardware.shutdown_timeout(Duration::from_secs(2));
        return result;
    }
    let runtime = match options.bus {
        BusChoice::Virtual => tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .start_paused(true)
            .build(),
        BusChoice::SocketCan { .. } => tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build(),
    }
    .map_err(RunError::Runtime)?;
    runtime.block_on(run(scenario, base, policy, options))
}

/// What the run notes around a `program` fault, for [`ProgramEnd`].
#[derive(Debug, Default)]
struct ProgramWatch {
    /// The injection was seen (the figures after it taken).
    seen: bool,
    /// The laser's pty's target, and how many of this process's descriptors had it open
    /// before the injection, and after it.
    laser_port: Option<PathBuf>,
    fds: (usize, usize),
    /// Recordings in the recorder's directory before the injection.
    recordings: usize,
    /// Command lines the laser had answered before the injection.
    laser_commands: u64,
}

impl ProgramWatch {
    /// Just before any step is carried out (cheap enough at the run loop's pace: a
    /// directory listing).
    fn before_injection(&mut self, devices: &Devices, config: &RobotConfig) {
        self.laser_port = std::fs::canonicalize(devices.laser().path()).ok();
        self.fds.0 = self.port_fds();
        self.laser_commands = devices.laser().stats().commands;
        self.recordings = rollator_robot::recorder::list_recordings(&config.recorder.directory)
            .map_or(0, |r| r.len());
    }

    /// 1 ms after the injection: the runtime has dropped a killed program's cancelled tasks
    /// (their endpoints and ports) by then; the drives' events from here on.
    async fn after_injection(&mut self, devices: &Devices) {
        self.seen = true;
        for side in Side::BOTH {
            devices.drive(side).take_events();
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
        self.fds.1 = self.port_fds();
    }

    fn port_fds(&self) -> usize {
        let Some(port) = &self.laser_port else {
            return 0;
        };
        std::fs::read_dir("/proc/self/fd").map_or(0, |dir| {
            dir.filter_map(Result::ok)
                .filter(|fd| std::fs::read_link(fd.path()).is_ok_and(|target| &target == port))
                .count()
        })
    }

    fn end(
        &self,
        at: Instant,
        killed: bool,
        shutdown: Option<rollator_robot::ShutdownReport>,
        devices: &Devices,
        taps: &[BusTap],
        config: &RobotConfig,
    ) -> ProgramEnd {
        let master = config.drives.master_node;
        let drive_watchdog = Side::BOTH.map(|side| {
            devices
                .drive(side)
                .take_events()
                .into_iter()
                .find_map(|event| match event {
                    rollator_drive_emulator::DriveEvent::HeartbeatLost { at: lost, node }
                        if node == master && lost >= at =>
                    {
                        Some(lost)
                    }
                    _ => None,
                })
        });
        let nodes = [config.drives.left.node, config.drives.right.node].map(u32::from);
        let from_program = |bus: usize, id: u32| {
            let sync = id == StreamIds::SYNC;
            if bus > 0 {
                return sync;
            }
            let node = id & 0x7F;
            let function = id & 0x780;
            let to_drive =
                nodes.contains(&node) && matches!(function, 0x200 | 0x300 | 0x400 | 0x500 | 0x600);
            id == 0x000 || sync || to_drive || id == 0x700 + u32::from(master)
        };
        let after: Vec<Instant> = taps
            .iter()
            .enumerate()
            .flat_map(|(bus, tap)| {
                tap.frames()
                    .into_iter()
                    .filter(move |f| f.at > at && from_program(bus, f.id))
                    .map(|f| f.at)
            })
            .collect();
        let recordings = rollator_robot::recorder::list_recordings(&config.recorder.directory)
            .map_or(0, |r| r.len());
        ProgramEnd {
            at,
            killed,
            shutdown,
            drive_watchdog,
            frames_after: (after.len(), after.iter().max().copied()),
            laser_port_fds: self.fds,
            recordings_after: recordings.saturating_sub(self.recordings),
            laser_commands_after: devices
                .laser()
                .stats()
                .commands
                .saturating_sub(self.laser_commands),
        }
    }
}

/// Shuts the program down after a failed run, logging how that went.
async fn robot_down(robot: RunningRobot) {
    if let Err(error) = robot.shutdown().await {
        tracing::warn!(error = %rollator_robot::error_chain(&error), "shutdown after a failed run");
    }
}

fn stream_ids(config: &RobotConfig) -> StreamIds {
    StreamIds {
        drives: [config.drives.left.node, config.drives.right.node],
        jr3: [config.jr3.left.node, config.jr3.right.node],
    }
}

/// What the run collects from the program as it goes.
#[derive(Debug, Default)]
struct Recorder {
    cycles: Vec<CycleObservation>,
    lost: u64,
    marks: Vec<(Instant, SafetyState, Option<String>, Option<StopKind>)>,
    state: SafetyState,
    armed_at: Option<Instant>,
    gaps_at_arming: Option<[u64; 2]>,
}

impl Recorder {
    /// Takes a status; true when it shows the robot armed for the first time.
    fn status(&mut self, doc: &StatusDocument, now: Instant) -> bool {
        let state = doc.safety.state;
        let fault = fault_text(doc);
        let stop = doc.safety.fault.as_ref().map(|f| f.stop);
        let changed = self
            .marks
            .last()
            .is_none_or(|(_, s, f, _)| *s != state || *f != fault);
        if changed {
            self.marks.push((now, state, fault, stop));
        }
        self.state = state;
        if state == SafetyState::Armed && self.armed_at.is_none() {
            self.armed_at = Some(now);
            return true;
        }
        false
    }
}
