//! The scenario's `[[fault]]` entries carried out during a run: each [`FaultSpec`] becomes one
//! or more timed steps on the emulators' fault injection (drives, JR3 sensors, laser), the
//! in-process buses (error frames, a babbling node), the world (the user out of view, hands
//! off, leaning on a handle), the program's control loop (delayed cycles) and the program
//! itself (its SIGTERM shutdown; killed: [`RunningRobot::kill`]).

use std::time::{Duration, Instant};

use rollator_can::{
    BusEvent, CanFrame, ErrorFrame, SocketCan, SocketCanError, SocketCanSender, TrySend,
    VirtualBus, bus_event,
};
use rollator_canopen::EmcyCode;
use rollator_robot::{RobotError, RunningRobot, ShutdownReport, Side};
use rollator_sim::{FaultBus, FaultKind, FaultSide, FaultSpec};
use rollator_time::{Clock, TokioClock};
use tokio::task::JoinHandle;

use crate::devices::{DeviceBus, Devices};
use crate::world::WorldHandle;

/// A fault as it was carried out.
#[derive(Debug, Clone, PartialEq)]
pub struct InjectedFault {
    /// The entry.
    pub spec: FaultSpec,
    /// When its first step was carried out (tokio's clock).
    pub at: Instant,
}

fn side(s: FaultSide) -> Side {
    match s {
        FaultSide::Left => Side::Left,
        FaultSide::Right => Side::Right,
    }
}

/// One primitive step.
#[derive(Debug, Clone, Copy)]
enum Step {
    DriveEmcy(Side, u16),
    DriveSilent(Side),
    DriveReboot(Side),
    StopHeartbeats(Side),
    Babble(FaultBus, u16, Duration),
    BusError(FaultBus, bool),
    Jr3Silent(Side),
    Jr3Lean(Side, f64),
    Jr3LosePair(Side),
    Jr3Reboot(Side),
    LaserUnplug,
    LaserReplug,
    LaserGarbage(usize),
    LaserStall(Duration),
    LaserChecksums(usize),
    HideLegs,
    HandsOff,
    Delay(Duration, u32),
    Terminate,
    Kill,
    /// Busy threads (count; SCHED_FIFO priority or SCHED_OTHER) for a time.
    CpuHog(usize, Option<i32>, Duration),
}

/// What became of the program after a `program` fault (SIGTERM, SIGKILL), as the run saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramEnd {
    /// When the program was asked to stop or was killed.
    pub at: Instant,
    /// Killed (SIGKILL), rather than asked to stop (SIGTERM).
    pub killed: bool,
    /// SIGTERM: the report of the shutdown it ran (`None`: it failed, or did not finish by
    /// the end of the run).
    pub shutdown: Option<ShutdownReport>,
    /// Per drive (left, right): when its own watchdog (the heartbeat consumer, 0x1016) found
    /// the master's heartbeat lost, after the injection.
    pub drive_watchdog: [Option<Instant>; 2],
    /// Frames the program sent after the injection, on either bus (drive bus: NMT, SYNC,
    /// RPDOs, SDO requests, the master's heartbeat; sensor bus: SYNC, the only frame the
    /// program sends there between its start-up and its shutdown), and the last one's time.
    pub frames_after: (usize, Option<Instant>),
    /// The laser's pty opened by this process (the program's and the emulator's own ends):
    /// just before the injection, and 1 ms after it.
    pub laser_port_fds: (usize, usize),
    /// Recordings written (directories) after the injection.
    pub recordings_after: usize,
    /// Command lines the laser received after the injection (a shutdown's QT; none from a
    /// killed program).
    pub laser_commands_after: u64,
}

/// Whether a fault needs the in-process bus: a babbling node. Its harm is arbitration (its
/// high-priority frames win every one, so nobody else's get on the wire), and only the
/// in-process bus has arbitration and a bit rate; vcan delivers every frame at once, so a
/// babbler there starves nobody. Error frames (bus-off, error-passive) go on either bus.
pub fn needs_virtual_bus(kind: &FaultKind) -> bool {
    matches!(kind, FaultKind::Babbling { .. })
}

/// Whether a fault is put on a bus as an error frame.
fn reports_bus_errors(kind: &FaultKind) -> Option<FaultBus> {
    match *kind {
        FaultKind::BusOff { bus } | FaultKind::ErrorPassive { bus } => Some(bus),
        _ => None,
    }
}

/// Where a bus's error frames are put: the in-process bus delivers them itself; on a SocketCAN
/// interface a raw socket of the run's own sends them, and the kernel passes them to every
/// socket whose error mask asks for their class, as it does a controller driver's reports.
#[derive(Debug)]
enum ErrorReporter {
    Virtual(VirtualBus),
    SocketCan(SocketCanSender),
}

impl ErrorReporter {
    fn report(&mut self, error: ErrorFrame) -> Result<(), String> {
        match self {
            ErrorReporter::Virtual(bus) => {
                bus.inject_error(error);
                Ok(())
            }
            ErrorReporter::SocketCan(sender) => sender
                .try_send(&CanFrame::Error(error))
                .map_err(|kind| format!("{}: {kind}", sender.interface())),
        }
    }
}

fn steps(spec: &FaultSpec) -> Vec<(f64, Step)> {
    let t = spec.time_s;
    match spec.kind {
        FaultKind::DriveEmcy { side: s, code } => vec![(t, Step::DriveEmcy(side(s), code))],
        FaultKind::DriveSilent { side: s } => vec![(t, Step::DriveSilent(side(s)))],
        FaultKind::DriveReboot { side: s } => vec![(t, Step::DriveReboot(side(s)))],
        FaultKind::HeartbeatLost { side: s } => vec![(t, Step::StopHeartbeats(side(s)))],
        FaultKind::Babbling {
            bus,
            id,
            duration_s,
        } => vec![(
            t,
            Step::Babble(bus, id, Duration::from_secs_f64(duration_s)),
        )],
        FaultKind::BusOff { bus } => vec![(t, Step::BusError(bus, true))],
        FaultKind::ErrorPassive { bus } => vec![(t, Step::BusError(bus, false))],
        FaultKind::Jr3Silent { side: s } => vec![(t, Step::Jr3Silent(side(s)))],
        FaultKind::Jr3Saturated { side: s, force_n } => {
            vec![(t, Step::Jr3Lean(side(s), force_n))]
        }
        FaultKind::Jr3CounterGaps {
            side: s,
            count,
            every_ms,
        } => (0..count)
            .map(|i| {
                (
                    t + f64::from(i) * every_ms as f64 / 1e3,
                    Step::Jr3LosePair(side(s)),
                )
            })
            .collect(),
        FaultKind::Jr3Bootup { side: s } => vec![(t, Step::Jr3Reboot(side(s)))],
        FaultKind::LaserUnplugged { replug_after_s } => {
            let mut steps = vec![(t, Step::LaserUnplug)];
            if let Some(after) = replug_after_s {
                steps.push((t + after, Step::LaserReplug));
            }
            steps
        }
        FaultKind::LaserGarbage {
            bytes,
            every_ms,
            duration_s,
        } => {
            let bursts = ((duration_s * 1e3) / every_ms as f64).ceil().max(1.0) as u64;
            (0..bursts)
                .map(|i| (t + (i * every_ms) as f64 / 1e3, Step::LaserGarbage(bytes)))
                .collect()
        }
        FaultKind::LaserStalled { duration_s } => vec![(
            t,
            // "For good" is longer than any run.
            Step::LaserStall(Duration::from_secs_f64(duration_s.unwrap_or(24.0 * 3600.0))),
        )],
        FaultKind::LaserChecksums { scans } => vec![(t, Step::LaserChecksums(scans))],
        FaultKind::FeetLost => vec![(t, Step::HideLegs)],
        FaultKind::HandsOff => vec![(t, Step::HandsOff)],
        FaultKind::ControlStall { duration_ms } => {
            vec![(t, Step::Delay(Duration::from_millis(duration_ms), 1))]
        }
        FaultKind::Overruns { cycles, late_us } => {
            vec![(t, Step::Delay(Duration::from_micros(late_us), cycles))]
        }
        FaultKind::Sigterm => vec![(t, Step::Terminate)],
        FaultKind::Sigkill => vec![(t, Step::Kill)],
        FaultKind::CpuHog {
            threads,
            duration_s,
            fifo_priority,
            ..
        } => vec![(
            t,
            Step::CpuHog(
                threads.map_or_else(crate::host::cpu_count, |n| n as usize),
                fifo_priority,
                Duration::from_secs_f64(duration_s),
            ),
        )],
    }
}

/// The scenario's faults, waiting for their times.
#[derive(Debug, Default)]
pub(crate) struct Injector {
    /// (scenario time, index of the spec, step), in time order.
    pending: Vec<(f64, usize, Step)>,
    next: usize,
    specs: Vec<FaultSpec>,
    /// Per spec: its first step was carried out.
    started: Vec<bool>,
    pub(crate) injected: Vec<InjectedFault>,
    babblers: Vec<JoinHandle<()>>,
    /// Per bus (drive bus, sensor bus): where its error frames go, opened by
    /// [`Injector::open_error_reporters`] for the buses that have an error-frame fault.
    error_reporters: [Option<ErrorReporter>; 2],
    /// An error frame that could not be sent (the interface went away).
    pub(crate) report_error: Option<String>,
    /// The shutdown a SIGTERM started.
    pub(crate) terminated: Option<JoinHandle<Result<ShutdownReport, RobotError>>>,
    /// When the program was asked to stop or killed (killed: true).
    pub(crate) program_end: Option<(Instant, bool)>,
    /// Deterministic noise for garbage bytes.
    noise: u64,
    /// The CPUs a CPU hog is pinned to (empty: any).
    pub(crate) hog_cpus: Vec<usize>,
    hogs: Vec<crate::host::Hog>,
    /// Each CPU hog's start and planned end (the instant clock), in order.
    pub(crate) hog_spans: Vec<(Instant, Instant)>,
    /// A hog thread that could not be pinned or prioritised.
    pub(crate) hog_error: Option<String>,
    /// CPU time the hogs' threads spent.
    pub(crate) hog_cpu: Duration,
}

impl Injector {
    pub(crate) fn new(specs: Vec<FaultSpec>) -> Self {
        let mut pending: Vec<(f64, usize, Step)> = specs
            .iter()
            .enumerate()
            .flat_map(|(i, spec)| steps(spec).into_iter().map(move |(t, s)| (t, i, s)))
            .collect();
        pending.sort_by(|a, b| a.0.total_cmp(&b.0));
        Injector {
            pending,
            next: 0,
            started: vec![false; specs.len()],
            specs,
            injected: Vec::new(),
            babblers: Vec::new(),
            error_reporters: [None, None],
            report_error: None,
            terminated: None,
            program_end: None,
            noise: 0x9E37_79B9_7F4A_7C15,
            hog_cpus: Vec::new(),
            hogs: Vec::new(),
            hog_spans: Vec::new(),
            hog_error: None,
            hog_cpu: Duration::ZERO,
        }
    }

    /// Opens where the error frames of the scenario's bus faults go, on `devices`' buses: on a
    /// SocketCAN interface, a send-only raw socket (refused: the interface cannot be opened).
    pub(crate) fn open_error_reporters(&mut self, devices: &Devices) -> Result<(), SocketCanError> {
        for spec in &self.specs {
            let Some(bus) = reports_bus_errors(&spec.kind) else {
                continue;
            };
            let slot = &mut self.error_reporters[bus_index(bus)];
            if slot.is_some() {
                continue;
            }
            *slot = Some(match bus_of(devices, bus) {
                DeviceBus::SocketCan(interface) => {
                    ErrorReporter::SocketCan(SocketCan::open_sender(interface)?)
                }
                DeviceBus::Virtual(bus) => ErrorReporter::Virtual(bus.clone()),
            });
        }
        Ok(())
    }

    /// When the next step is due, with the robot armed at `armed`.
    pub(crate) fn next_due(&self, armed: Instant) -> Option<Instant> {
        self.pending
            .get(self.next)
            .map(|(t, _, _)| armed + Duration::from_secs_f64(*t))
    }

    /// Whether a step on the program itself (SIGTERM, SIGKILL) is due at `now`.
    pub(crate) fn program_step_due(&self, armed: Instant, now: Instant) -> bool {
        self.pending[self.next..]
            .iter()
            .take_while(|(t, _, _)| armed + Duration::from_secs_f64(*t) <= now)
            .any(|(_, _, step)| matches!(step, Step::Terminate | Step::Kill))
    }

    /// Carries out every step due at `now`; a SIGTERM or SIGKILL takes the program out of
    /// `robot`.
    pub(crate) fn apply_due(
        &mut self,
        armed: Instant,
        now: Instant,
        devices: &Devices,
        world: &WorldHandle,
        robot: &mut Option<RunningRobot>,
    ) {
        while let Some(&(t, index, step)) = self.pending.get(self.next) {
            if armed + Duration::from_secs_f64(t) > now {
                break;
            }
            self.next += 1;
            if !std::mem::replace(&mut self.started[index], true) {
                tracing::info!(fault = %self.specs[index].kind.label(), t_s = t, "fault injected");
                self.injected.push(InjectedFault {
                    spec: self.specs[index],
                    at: TokioClock.now(),
                });
            }
            self.apply(step, devices, world, robot);
        }
    }

    fn bus(devices: &Devices, bus: FaultBus) -> Option<&VirtualBus> {
        bus_of(devices, bus).virtual_bus()
    }

    fn apply(
        &mut self,
        step: Step,
        devices: &Devices,
        world: &WorldHandle,
        robot: &mut Option<RunningRobot>,
    ) {
        match step {
            Step::DriveEmcy(s, code) => devices.drive(s).inject_fault(EmcyCode(code)),
            Step::DriveSilent(s) => devices.drive(s).set_silent(true),
            Step::DriveReboot(s) => devices.drive(s).reboot(),
            Step::StopHeartbeats(s) => devices.drive(s).stop_heartbeats(true),
            Step::Babble(bus, id, duration) => {
                if let Some(bus) = Self::bus(devices, bus) {
                    self.babblers
                        .push(tokio::spawn(babble(bus.clone(), id, duration)));
                }
            }
            Step::BusError(bus, off) => {
                let events: &[BusEvent] = if off {
                    &[BusEvent::BusOff]
                } else {
                    &[
                        BusEvent::Controller(bus_event::ControllerProblem::RxPassive),
                        BusEvent::Controller(bus_event::ControllerProblem::TxPassive),
                    ]
                };
                let error = bus_event::encode(events);
                match self.error_reporters[bus_index(bus)].as_mut() {
                    Some(reporter) => {
                        if let Err(problem) = reporter.report(error) {
                            tracing::error!(%problem, "the fault's error frame was not sent");
                            self.report_error.get_or_insert(format!(
                                "the error frame of a bus fault was not sent on {problem}"
                            ));
                        }
                    }
                    None => {
                        self.report_error.get_or_insert(
                            "a bus fault's error reporter was not opened".to_string(),
                        );
                    }
                }
            }
            Step::Jr3Silent(s) => devices.jr3(s).set_silent(true),
            Step::Jr3Lean(s, force) => world.set_overrides(|o| o.lean_n[s.index()] = Some(force)),
            Step::Jr3LosePair(s) => devices.jr3(s).corrupt_next_pairs(1),
            Step::Jr3Reboot(s) => devices.jr3(s).reboot(),
            Step::LaserUnplug => devices.laser().unplug(),
            Step::LaserReplug => devices.laser().replug(),
            Step::LaserGarbage(bytes) => {
                let garbage: Vec<u8> = (0..bytes)
                    .map(|_| {
                        // xorshift: printable-looking bytes and control characters alike.
                        self.noise ^= self.noise << 13;
                        self.noise ^= self.noise >> 7;
                        self.noise ^= self.noise << 17;
                        self.noise as u8
                    })
                    .collect();
                devices.laser().inject_garbage(garbage);
            }
            Step::LaserStall(duration) => devices.laser().stall_for(duration),
            Step::LaserChecksums(scans) => devices.laser().corrupt_checksums(scans, 2),
            Step::HideLegs => world.set_overrides(|o| o.legs_hidden = true),
            Step::HandsOff => world.set_overrides(|o| o.hands_off = true),
            Step::Delay(delay, cycles) => {
                if let Some(robot) = robot {
                    robot.runtime_control().inject_delay(delay, cycles);
                }
            }
            // What `rollator run` does on SIGTERM (`RunningRobot::run_until_signal`): the
            // program's own shutdown, while the world goes on.
            Step::Terminate => {
                if let Some(robot) = robot.take() {
                    self.program_end = Some((TokioClock.now(), false));
                    self.terminated = Some(tokio::spawn(robot.shutdown()));
                }
            }
            Step::Kill => {
                if let Some(robot) = robot.take() {
                    self.program_end = Some((TokioClock.now(), true));
                    robot.kill();
                }
            }
            Step::CpuHog(threads, fifo, duration) => {
                let hog = crate::host::Hog::start(threads, &self.hog_cpus, fifo, duration);
                self.hog_spans.push(hog.span);
                self.hogs.push(hog);
            }
        }
    }

    /// Stops the babbling nodes and the CPU hogs.
    pub(crate) fn stop(&mut self) {
        for task in self.babblers.drain(..) {
            task.abort();
        }
        for mut hog in self.hogs.drain(..) {
            match hog.stop() {
                Ok(cpu) => self.hog_cpu += cpu,
                Err(error) => {
                    self.hog_error.get_or_insert(format!(
                        "a CPU hog thread could not be pinned to {:?} or given its priority: {error}",
                        self.hog_cpus
                    ));
                }
            }
        }
    }
}

impl Drop for Injector {
    fn drop(&mut self) {
        self.stop();
    }
}

fn bus_of(devices: &Devices, bus: FaultBus) -> &DeviceBus {
    match bus {
        FaultBus::Drives => devices.drive_bus(),
        FaultBus::Sensors => devices.sensor_bus(),
    }
}

fn bus_index(bus: FaultBus) -> usize {
    match bus {
        FaultBus::Drives => 0,
        FaultBus::Sensors => 1,
    }
}

/// Frames back to back at `id` for `duration`: the sender's queue is kept topped up every
/// millisecond, so the bus always has one of them waiting and it wins every arbitration
/// against the higher ids.
async fn babble(bus: VirtualBus, id: u16, duration: Duration) {
    let mut sender = bus.sender_with_capacity(64);
    let frame = CanFrame::data_std(id, &[0x55; 8]);
    let until = TokioClock.now() + duration;
    while TokioClock.now() < until {
        while sender.try_send(&frame).is_ok() {}
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
}
