//! The robot program: start-up, the running program's tasks around the control thread, and
//! the controlled shutdown. `rollator run` and the simulator both call [`start`].
//!
//! # Start-up, in order (each step logged with its outcome and duration)
//! 1. **Buses**: each SocketCAN interface is checked through netlink (up, error-active, at
//!    the configured bitrate; vcan has no bitrate and is accepted as such), then endpoints
//!    are opened. The in-process bus ([`BusPort::Virtual`]) needs no check.
//! 2. **Bus budget**: the periodic load of each bus at its bitrate (the configuration check
//!    refused an overload already; the figures are logged).
//! 3. **Drives**: each drive must answer an SDO upload of 0x1000, then the CANopen master
//!    ([`rollator_canopen::spawn`], external cycle) boots both: configuration with read-back,
//!    drive-side watchdog, NMT start.
//! 4. **JR3 sensors**: ping, start streaming, full scales, settle, zero the offsets (with hands
//!    off). In sync mode the sensors answer SYNCs only, and the control thread that sends them
//!    does not run yet: a **temporary SYNC task** on the async side sends the sensor bus's
//!    SYNC at the control period (tokio's timer, 1 ms resolution, good enough for zeroing)
//!    from here until the control thread's first cycle has sent its own; for that short
//!    overlap the sensors see up to two SYNCs a period, which costs nothing (every SYNC gives
//!    a sample, the frame counter has no gap).
//! 5. **Laser**: the SCIP driver identifies the sensor (VV, PP, II), checks the model,
//!    synchronises the clocks (TM) and starts streaming.
//! 6. **Feet tracker**, then the **control thread** ([`ControlLoop::Realtime`]: the runtime's
//!    SCHED_FIFO thread; [`ControlLoop::VirtualTime`]: the same cycle and sink as a task on
//!    tokio's, possibly paused, clock), whose [`RobotSink`] sends the drive bus's SYNC and
//!    RPDOs and the sensor bus's SYNC each period.
//! 7. The bridges, the safety monitor's task, diagnostics and the status socket start; the
//!    monitor leaves `Starting` (the drives switched off, the robot disarmed), and systemd is
//!    told `READY=1`.
//!
//! # Running
//! * JR3 samples -> [`rollator_jr3::HandleForceEstimator`] -> the handle publisher, stamped with
//!   the newest sample's receive time; laser scans -> [`rollator_feet_tracking::FeetTracker`]
//!   -> the feet publisher (the measurement stamped with the scan's time); every new drive TPDO
//!   -> the odometry publisher (measured wheel speeds), woken by the master's feedback
//!   notification, not by polling.
//! * The safety task steps the [`crate::SafetyMonitor`] every `min(period, 5 ms)` with a
//!   snapshot of every device and the newest cycle report, carries out its requests (arm,
//!   disarm, fault stop, clear on the control thread; enable, hold, quick stop, disable,
//!   fault reset on the drives), logs its events and publishes the [`StatusDocument`].
//! * The diagnostics task drains the control thread's ring every 10 ms: the runtime's
//!   [`rollator_runtime::DiagnosticsLog`] logs overruns and state changes, each record goes to
//!   the [`RunningRobot::cycle_records`] subscribers (a bounded broadcast: a subscriber that
//!   lags loses the oldest records and is told how many; the drain never waits) and into the
//!   health summary, logged every `diagnostics.summary_interval_ms`.
//!
//! # Shutdown ([`RunningRobot::shutdown`])
//! A controlled stop through the safety monitor (the control thread ramps to zero at
//! `controller.limits.stop_deceleration`, bounded by `safety.stop_timeout_ms`, then the
//! drives quick-stop), the control thread disarmed, the drives disabled, the master's shutdown
//! (disable, NMT stop), then the control loop, the JR3 streams (STOP) and the laser (QT).
//! A killed process is covered by the drives' own watchdog.

mod error;
mod sink;
mod tasks;
mod transport;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rollator_can::VirtualBus;
use rollator_can::netlink::{self, ControllerState};
use rollator_canopen::{BusHandle, BusStatus, DrivePhase, NodeId, SyncWriter};
use rollator_control::Controller;
use rollator_feet_tracking::FeetTracker;
use rollator_jr3::{HandleForceEstimator, Jr3Driver};
use rollator_runtime::{
    ControlCycle, ControlThread, CycleRecord, DiagnosticsLog, RuntimeControl, ThreadConfig,
};
use rollator_scip::LaserHandle;
use rollator_time::{Clock, TokioClock};
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::task::JoinHandle;
use tracing::Instrument;

pub use self::error::{InterfaceProblem, RobotError, StartupError};
pub use self::sink::RobotSink;
use self::tasks::{SafetyCommand, SharedHealth, StopOutcome};
use self::transport::AnyTransport;
pub(crate) use self::transport::BusOpener;
pub use self::transport::{AnySender, BusTransportError};
use crate::config::{CanBus, Jr3Mode, RobotConfig, Transport};
use crate::convert;
use crate::notify::{CycleCounters, Notifier, WatchdogFeeder, watchdog_from_env};
use crate::preflight::{laser_model_matches, probe_drive};
use crate::safety::{SafetyConfig, SafetyMonitor, SafetyState, Side};
use crate::status::{StatusDocument, StatusServer};

/// Where the program's devices are: hardware or simulation, chosen by the configuration
/// (`buses.*.transport = "socketcan" | "virtual"`) and given here.
#[derive(Debug)]
pub struct Platform {
    /// The drive bus.
    pub drive_bus: BusPort,
    /// The sensor bus (the same [`VirtualBus`] as the drive bus when the configuration names
    /// one bus twice).
    pub sensor_bus: BusPort,
    /// The laser.
    pub laser: LaserPort,
    /// How the control loop runs.
    pub control_loop: ControlLoop,
}

impl Platform {
    /// The robot: both buses on SocketCAN (the configuration's interface names), the laser at
    /// `laser.device`, the real-time control thread.
    pub fn hardware() -> Self {
        Platform {
            drive_bus: BusPort::SocketCan,
            sensor_bus: BusPort::SocketCan,
            laser: LaserPort::Device,
            control_loop: ControlLoop::Realtime,
        }
    }
}

/// One CAN bus.
#[derive(Debug, Clone)]
pub enum BusPort {
    /// The SocketCAN interface named by the configuration (`can-drives`, `vcan0`); needs
    /// `transport = "socketcan"`.
    SocketCan,
    /// The in-process bus (the simulator, tests); needs `transport = "virtual"`.
    Virtual(VirtualBus),
}

/// The laser.
#[derive(Debug)]
pub enum LaserPort {
    /// The configuration's `laser.device` path: a tty, a udev name or an emulator's pty.
    Device,
    /// A SCIP driver the caller started on a port of its own (e.g. an in-memory emulated
    /// laser on a paused clock) with [`convert::laser_driver_config`]; start-up waits for it
    /// to identify the sensor and stream, as for a device. Its bytes are not in the flight
    /// recorder (use [`LaserPort::Opener`] for that).
    Driver(LaserHandle),
    /// A port of the caller's (e.g. an in-memory emulated laser): the program starts the SCIP
    /// driver on it, as for a device, and the flight recorder taps it.
    Opener(crate::recorder::LaserOpener),
}

/// How the control loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlLoop {
    /// The runtime's real-time thread ([`rollator_runtime::spawn`]): SCHED_FIFO, locked
    /// memory, absolute `CLOCK_MONOTONIC` deadlines.
    Realtime,
    /// The same cycle and sink as a task on the current tokio runtime's clock
    /// (`rollator_runtime::run_on_tokio`): with a paused clock the whole program runs in
    /// virtual time.
    VirtualTime,
}

/// The sink type of the running program's control loop.
pub type ProgramSink = RobotSink<AnySender, AnySender>;

/// The control loop as it runs.
#[derive(Debug)]
enum LoopHandle {
    Thread(ControlThread<ProgramSink>),
    Task(JoinHandle<(ControlCycle, ProgramSink)>),
}

/// Capacity of the [`RunningRobot::cycle_records`] broadcast: 2 s at 1 kHz.
pub const CYCLE_RECORDS_CAPACITY: usize = 2048;

/// What [`RunningRobot::shutdown`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ShutdownReport {
    /// The controlled stop, if the robot was armed or stopping when asked to stop.
    pub stop: Option<StopReport>,
    /// The safety state when the controlled stop was over.
    pub safety_state: SafetyState,
    /// Both drives reported leaving *Operation enabled* before the master's shutdown.
    pub drives_disabled: bool,
    /// The CANopen master finished its shutdown (drives disabled, the master quiet).
    pub master_stopped: bool,
    /// The NMT Stop to both drives went out.
    pub nmt_stopped: bool,
    /// Control cycles run in all.
    pub cycles: u64,
    /// Missed deadlines in all.
    pub overruns: u64,
    /// How long the shutdown took.
    pub took: Duration,
    /// The flight recorder's recording of the shutdown, if it was written.
    pub recording: Option<std::path::PathBuf>,
}

/// How the controlled stop of a shutdown ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopReport {
    /// Measured standstill reached (rather than the stop timeout).
    pub standstill: bool,
    /// From the request to the end of the stop.
    pub took: Duration,
}

/// The running program. Dropping it without [`RunningRobot::shutdown`] aborts the tasks and
/// stops the control thread; the drives then stop by their own watchdog.
#[derive(Debug)]
pub struct RunningRobot {
    config: RobotConfig,
    started: Instant,
    bus: BusHandle,
    bus_task: JoinHandle<Result<(), rollator_canopen::BusError>>,
    control: RuntimeControl,
    control_loop: Option<LoopHandle>,
    status: watch::Receiver<StatusDocument>,
    records: broadcast::Sender<CycleRecord>,
    safety: mpsc::Sender<SafetyCommand>,
    safety_task: JoinHandle<()>,
    stop_bridges: watch::Sender<bool>,
    handles_task: JoinHandle<[Jr3Driver<AnyTransport>; 2]>,
    laser_task: JoinHandle<LaserHandle>,
    /// The SCIP driver's task (owned by the feet task's handle), for [`RunningRobot::kill`].
    laser_driver: tokio::task::AbortHandle,
    background: Vec<JoinHandle<()>>,
    notifier: Option<Notifier>,
    shared: Arc<Mutex<SharedHealth>>,
    drive_opener: BusOpener,
    recorder: Option<Arc<crate::recorder::FlightRecorder>>,
}

fn now() -> Instant {
    TokioClock.now()
}

/// Logs one start-up step with its outcome and duration.
async fn step<T, F>(name: &'static str, work: F) -> Result<T, StartupError>
where
    F: Future<Output = Result<T, StartupError>>,
{
    let begun = now();
    tracing::info!(step = name, "start-up: {name}");
    let result = work.await;
    let took_ms = now().saturating_duration_since(begun).as_secs_f64() * 1e3;
    match &result {
        Ok(_) => tracing::info!(step = name, took_ms, "start-up: {name}: done"),
        Err(error) => tracing::error!(
            step = name,
            took_ms,
            error = %crate::error_chain(error),
            "start-up: {name}: failed"
        ),
    }
    result
}

fn check_platform(config: &RobotConfig, platform: &Platform) -> Result<(), StartupError> {
    let fits = |key: &'static str, bus: &CanBus, port: &BusPort| match (bus.transport, port) {
        (Transport::Socketcan, BusPort::SocketCan) | (Transport::Virtual, BusPort::Virtual(_)) => {
            Ok(())
        }
        (Transport::Virtual, BusPort::SocketCan) => Err(StartupError::Platform {
            key,
            reason: "\"virtual\" is the in-process bus, which only exists inside a program \
                     that runs the emulators itself (`rollator sim`, tests): use \"socketcan\" \
                     with an interface"
                .into(),
        }),
        (Transport::Socketcan, BusPort::Virtual(_)) => Err(StartupError::Platform {
            key,
            reason: "\"socketcan\", but the platform gives the in-process bus".into(),
        }),
    };
    fits(
        "buses.drives.transport",
        &config.buses.drives,
        &platform.drive_bus,
    )?;
    fits(
        "buses.sensors.transport",
        &config.buses.sensors,
        &platform.sensor_bus,
    )
}

/// Checks a SocketCAN interface through netlink: up, able to communicate, at the bitrate.
fn check_interface(key: &'static str, bus: &CanBus) -> Result<(), StartupError> {
    let interface = &bus.interface;
    let problem = |problem| StartupError::Interface {
        key,
        interface: interface.clone(),
        problem,
    };
    let up = netlink::is_up(interface).map_err(|e| problem(InterfaceProblem::Netlink(e)))?;
    if !up {
        return Err(problem(InterfaceProblem::Down(interface.clone())));
    }
    let state =
        netlink::controller_state(interface).map_err(|e| problem(InterfaceProblem::Netlink(e)))?;
    let bitrate = netlink::bitrate(interface).map_err(|e| problem(InterfaceProblem::Netlink(e)))?;
    match (state, bitrate) {
        (Some(state), _) if !state.can_communicate() => {
            Err(problem(InterfaceProblem::State(state)))
        }
        (_, Some(found)) if found != bus.bitrate => Err(problem(InterfaceProblem::Bitrate {
            found,
            configured: bus.bitrate,
        })),
        (None, None) => {
            tracing::info!(
                interface = %interface,
                "{interface} is a virtual CAN interface (vcan): no bitrate or controller state to check"
            );
            Ok(())
        }
        (Some(_), None) => Err(problem(InterfaceProblem::NoBitrate)),
        (state, Some(found)) => {
            let state = state.unwrap_or(ControllerState::ErrorActive);
            tracing::info!(interface = %interface, bitrate = found, ?state, "interface up");
            Ok(())
        }
    }
}

fn node_of(config: &RobotConfig, side: Side) -> NodeId {
    let raw = match side {
        Side::Left => config.drives.left.node,
        Side::Right => config.drives.right.node,
    };
    NodeId::new(raw).expect("a checked configuration has valid node ids")
}

fn jr3_node(config: &RobotConfig, side: Side) -> u8 {
    match side {
        Side::Left => config.jr3.left.node,
        Side::Right => config.jr3.right.node,
    }
}

fn open(
    opener: &BusOpener,
    interface: &str,
    what: &'static str,
    errors: bool,
) -> Result<AnyTransport, StartupError> {
    opener.open(errors).map_err(|source| StartupError::Open {
        interface: interface.to_string(),
        what,
        source,
    })
}

/// Starts the robot program on `platform` with a configuration (checked here first): the
/// start-up steps in order (see the module documentation), then every task. Returns once the
/// program runs, the safety monitor is disarmed and systemd has been told READY.
pub async fn start(config: RobotConfig, platform: Platform) -> Result<RunningRobot, StartupError> {
    let started = now();
    config.validate()?;
    check_platform(&config, &platform)?;
    let Platform {
        drive_bus,
        sensor_bus,
        laser,
        control_loop,
    } = platform;
    let period = config.control_period();
    let drives_if = config.buses.drives.interface.clone();
    let sensors_if = config.buses.sensors.interface.clone();
    let same_bus =
        config.buses.drives.transport == config.buses.sensors.transport && drives_if == sensors_if;
    let drive_opener = BusOpener::new(&drive_bus, &drives_if);
    let sensor_opener = BusOpener::new(&sensor_bus, &sensors_if);
    // Flight recorder (recorder/): its rings now, its sources once the control loop runs.
    let recorder = crate::recorder::FlightRecorder::new(&config, started, same_bus).map(Arc::new);

    step("buses", async {
        for (key, bus, port) in [
            ("buses.drives.interface", &config.buses.drives, &drive_bus),
            (
                "buses.sensors.interface",
                &config.buses.sensors,
                &sensor_bus,
            ),
        ] {
            match port {
                BusPort::SocketCan => check_interface(key, bus)?,
                BusPort::Virtual(_) => {
                    tracing::info!(interface = %bus.interface, "in-process bus")
                }
            }
        }
        Ok(())
    })
    .await?;

    step("bus budget", async {
        let (drives, sensors) = convert::bus_loads(&config)
            .map_err(|e| StartupError::Config(e.into_config_error("configuration", None)))?;
        tracing::info!(
            drive_bus_percent = drives * 100.0,
            sensor_bus_percent = sensors * 100.0,
            "periodic load (worst-case stuffing): {drives_if} {:.1} %, {sensors_if} {:.1} %",
            drives * 100.0,
            sensors * 100.0
        );
        Ok(())
    })
    .await?;

    let (bus, bus_task, drive_ids) = step("drives", async {
        let mut probe = open(&drive_opener, &drives_if, "the drive probe", false)?;
        for side in Side::BOTH {
            let node = node_of(&config, side);
            let sdo_timeout = Duration::from_millis(match side {
                Side::Left => config.drives.left.sdo_timeout_ms,
                Side::Right => config.drives.right.sdo_timeout_ms,
            });
            let span = tracing::info_span!("drive", name = side.name(), node = node.raw());
            // A drive left NMT-stopped (by this program's last shutdown, or another master's)
            // serves no SDO: bring it to pre-operational first, where the master's boot starts
            // anyway. A drive already pre-operational ignores the command.
            let pre_operational = rollator_canopen::NmtFrame {
                command: rollator_canopen::NmtCommand::EnterPreOperational,
                target: rollator_canopen::NmtTarget::Node(node),
            };
            rollator_can::CanTransport::send(&mut probe, &pre_operational.encode())
                .await
                .map_err(|source| StartupError::Open {
                    interface: drives_if.clone(),
                    what: "the drive probe",
                    source,
                })?;
            let answer = probe_drive(&mut probe, node, sdo_timeout)
                .instrument(span.clone())
                .await
                .map_err(|source| StartupError::Open {
                    interface: drives_if.clone(),
                    what: "the drive probe",
                    source,
                })?;
            match answer.device_type {
                Ok(device_type) => span.in_scope(|| {
                    tracing::info!(
                        device_type = format!("0x{device_type:08X}"),
                        "drive answers"
                    )
                }),
                Err(source) => {
                    return Err(StartupError::DriveSilent {
                        name: side.name(),
                        node: node.raw(),
                        interface: drives_if.clone(),
                        timeout: sdo_timeout,
                        source,
                    });
                }
            }
        }
        drop(probe);
        let mut bus_config = convert::drive_bus_config(&config).external_cycle();
        if let rollator_canopen::CycleSource::External(external) = &mut bus_config.cycle {
            // Twenty periods at least: a slow control period must not look like a stall.
            let limit = (period * 20).max(external.writer_timeout);
            external.writer_timeout = limit;
            external.supervision_timeout = limit;
            // A drive the writer may no longer move (the master's task held off its CPU, the
            // feedback stale) stops at the controlled stop's deceleration, not by a step to
            // zero: in CSV mode that is the drive's hardest stop (7.5 m/s² measured).
            external.stop_ramp_rad_s2 =
                config.controller.limits.stop_deceleration / config.drives.wheel_radius_m;
        }
        let transport = open(&drive_opener, &drives_if, "the CANopen master", true)?;
        let (bus, task) =
            rollator_canopen::spawn(transport, bus_config).map_err(StartupError::DriveBus)?;
        let ids = [
            bus.drive("left")
                .expect("the master has the configured drives"),
            bus.drive("right")
                .expect("the master has the configured drives"),
        ];
        let boot = Duration::from_millis(
            config
                .drives
                .left
                .boot_timeout_ms
                .max(config.drives.right.boot_timeout_ms),
        ) * 2
            + Duration::from_secs(1);
        let booted = tokio::time::timeout(
            boot,
            bus.wait_for(|s| s.drives.iter().all(|d| d.phase == DrivePhase::Running)),
        )
        .await;
        if !matches!(booted, Ok(Ok(_))) {
            let status = bus.status();
            let side = Side::BOTH
                .into_iter()
                .find(|&side| status.drive(ids[side.index()]).phase != DrivePhase::Running)
                .unwrap_or(Side::Left);
            let drive = status.drive(ids[side.index()]);
            task.abort();
            return Err(StartupError::DriveBoot {
                name: side.name(),
                node: drive.node.raw(),
                interface: drives_if.clone(),
                waited: boot,
                phase: drive.phase,
                source: drive.error.clone().map(Box::new),
            });
        }
        for side in Side::BOTH {
            let status = bus.status();
            let d = status.drive(ids[side.index()]);
            tracing::info_span!("drive", name = side.name(), node = d.node.raw())
                .in_scope(|| tracing::info!(nmt = ?d.nmt, state = ?d.state, "drive started"));
        }
        Ok((bus, task, ids))
    })
    .await?;

    // From here on a failure must stop the master (which disables the drives).
    let fail = |bus: &BusHandle, error: StartupError| {
        let _ = bus.shutdown();
        error
    };

    let jr3_sync = config.jr3.mode == Jr3Mode::Sync;
    let temporary_sync = if jr3_sync {
        let opener = if same_bus {
            &drive_opener
        } else {
            &sensor_opener
        };
        let sender = opener.sender().map_err(|source| {
            fail(
                &bus,
                StartupError::Open {
                    interface: sensors_if.clone(),
                    what: "the temporary SYNC",
                    source,
                },
            )
        })?;
        Some(tokio::spawn(tasks::temporary_sync(
            SyncWriter::new(sender, None),
            period,
        )))
    } else {
        None
    };
    let stop_temporary_sync = |task: &Option<JoinHandle<()>>| {
        if let Some(task) = task {
            task.abort();
        }
    };

    let jr3 = step("jr3 sensors", async {
        let mut drivers = Vec::with_capacity(2);
        for side in Side::BOTH {
            let transport = open(&sensor_opener, &sensors_if, "a JR3 driver", false)?;
            drivers.push(Jr3Driver::new(
                transport,
                convert::jr3_config(&config, side),
            ));
        }
        let wait =
            Duration::from_millis(config.jr3.ack_timeout_ms * 8 + config.jr3.settle_before_zero_ms)
                + Duration::from_secs(2);
        let (left, right) = {
            let mut it = drivers.into_iter();
            (it.next().expect("two"), it.next().expect("two"))
        };
        let init = |mut driver: Jr3Driver<AnyTransport>, side: Side| {
            let node = jr3_node(&config, side);
            let interface = sensors_if.clone();
            let span = tracing::info_span!("jr3", handle = side.name(), node);
            async move {
                match tokio::time::timeout(wait, driver.initialise()).await {
                    Ok(Ok(scales)) => {
                        tracing::info!(?scales, "initialised and zeroed (hands off)");
                        Ok(driver)
                    }
                    Ok(Err(source)) => Err(StartupError::Jr3 {
                        handle: side.name(),
                        node,
                        interface,
                        source,
                    }),
                    Err(_) => Err(StartupError::Jr3Timeout {
                        handle: side.name(),
                        node,
                        interface,
                        waited: wait,
                    }),
                }
            }
            .instrument(span)
        };
        let (left, right) = tokio::join!(init(left, Side::Left), init(right, Side::Right));
        Ok([left?, right?])
    })
    .await
    .map_err(|e| {
        stop_temporary_sync(&temporary_sync);
        fail(&bus, e)
    })?;

    let device = config.laser.device.clone();
    let laser = step("laser", async {
        let handle = match laser {
            LaserPort::Device => {
                let serial = rollator_scip::SerialOpener::new(&device);
                match &recorder {
                    // Flight recorder: the laser's bytes.
                    Some(r) => rollator_scip::spawn(
                        r.tap_laser(serial),
                        convert::laser_driver_config(&config),
                    ),
                    None => rollator_scip::spawn(serial, convert::laser_driver_config(&config)),
                }
                .map_err(|source| StartupError::LaserDriver {
                    device: device.clone(),
                    source,
                })?
            }
            LaserPort::Driver(handle) => handle,
            LaserPort::Opener(opener) => match &recorder {
                // Flight recorder: the laser's bytes.
                Some(r) => {
                    rollator_scip::spawn(r.tap_laser(opener), convert::laser_driver_config(&config))
                }
                None => rollator_scip::spawn(opener, convert::laser_driver_config(&config)),
            }
            .map_err(|source| StartupError::LaserDriver {
                device: device.clone(),
                source,
            })?,
        };
        let wait =
            (Duration::from_millis(config.laser.reply_timeout_ms) * 10).max(Duration::from_secs(5));
        let mut status = handle.watch_status();
        let streaming = tokio::time::timeout(
            wait,
            status.wait_for(|s| {
                s.phase == rollator_scip::Phase::Streaming
                    || s.phase == rollator_scip::Phase::Stopped
            }),
        )
        .await
        .ok()
        .and_then(Result::ok)
        .map(|s| s.clone());
        drop(status);
        let Some(state) = streaming.filter(|s| s.phase == rollator_scip::Phase::Streaming) else {
            let last_error = handle.status().last_error;
            handle.shutdown().await;
            return Err(StartupError::LaserSilent {
                device: device.clone(),
                waited: wait,
                last_error,
            });
        };
        let identity = state
            .identity
            .clone()
            .expect("streaming after identification");
        let expected = config.laser.model.name();
        if !laser_model_matches(&identity, expected) {
            handle.shutdown().await;
            return Err(StartupError::LaserModel {
                device: device.clone(),
                expected,
                found: identity.params.model.clone(),
            });
        }
        tracing::info_span!("laser", path = %device.display()).in_scope(|| {
            tracing::info!(
                model = %identity.params.model,
                serial = %identity.version.serial,
                sync_rtt = ?state.sync_rtt,
                drift_ppm = state.clock_drift_ppm,
                "identified, clocks synchronised, streaming"
            )
        });
        Ok(handle)
    })
    .await
    .map_err(|e| {
        stop_temporary_sync(&temporary_sync);
        fail(&bus, e)
    })?;

    let (first, last) = config.laser.model.step_range();
    let tracker = match step("feet tracker", async {
        FeetTracker::new(
            convert::feet_tracker_config(&config),
            usize::from(last - first) + 1,
        )
        .map_err(StartupError::FeetTracker)
    })
    .await
    {
        Ok(tracker) => tracker,
        Err(e) => {
            stop_temporary_sync(&temporary_sync);
            laser.shutdown().await;
            return Err(fail(&bus, e));
        }
    };

    let counters = Arc::new(CycleCounters::default());
    let started_loop = step("control thread", async {
        let controller = Controller::new(convert::controller_config(&config))
            .map_err(StartupError::Controller)?;
        let (mut cycle, driver) = ControlCycle::new(controller, convert::cycle_config(&config))
            .map_err(StartupError::ControlThread)?;
        // Flight recorder: the controller's state every few hundred cycles, for a replay.
        let snapshots = recorder
            .is_some()
            .then(|| cycle.snapshots(crate::recorder::FlightRecorder::snapshot_every(&config)));
        let open_sender = |opener: &BusOpener, interface: &str| {
            opener.sender().map_err(|source| StartupError::Open {
                interface: interface.to_string(),
                what: "the control thread's sender",
                source,
            })
        };
        let writer = bus
            .cyclic_writer(open_sender(&drive_opener, &drives_if)?)
            .map_err(|e| {
                StartupError::ControlThread(rollator_runtime::RuntimeError::Config {
                    key: "drives",
                    reason: e.to_string().into(),
                })
            })?;
        let sensor_sync = if jr3_sync && !same_bus {
            Some(SyncWriter::new(
                open_sender(&sensor_opener, &sensors_if)?,
                None,
            ))
        } else {
            None
        };
        let sink = RobotSink::new(
            writer,
            drive_ids[0],
            drive_ids[1],
            sensor_sync,
            Arc::clone(&counters),
            period,
        );
        let handle = match control_loop {
            ControlLoop::Realtime => LoopHandle::Thread(
                rollator_runtime::spawn(
                    cycle,
                    sink,
                    ThreadConfig {
                        realtime: convert::realtime_config(&config),
                        on_start: None,
                        on_stop: None,
                    },
                )
                .map_err(StartupError::ControlThread)?,
            ),
            ControlLoop::VirtualTime => {
                LoopHandle::Task(tokio::spawn(rollator_runtime::run_on_tokio(cycle, sink)))
            }
        };
        Ok((handle, driver, snapshots))
    })
    .await;
    let (loop_handle, mut driver, snapshots) = match started_loop {
        Ok(started) => started,
        Err(e) => {
            stop_temporary_sync(&temporary_sync);
            laser.shutdown().await;
            return Err(fail(&bus, e));
        }
    };
    let control = driver.control.clone();
    // The control loop sends the SYNCs from its first cycle on: wait for it, then end the
    // temporary SYNC.
    let first_cycle = async {
        loop {
            if driver.reports.read().is_some() {
                break;
            }
            tokio::time::sleep(period.max(Duration::from_millis(1))).await;
        }
    };
    let wait = Duration::from_secs(2).max(period * 20);
    let first = tokio::time::timeout(wait, first_cycle).await;
    stop_temporary_sync(&temporary_sync);
    if first.is_err() {
        control.request_shutdown();
        laser.shutdown().await;
        return Err(fail(&bus, StartupError::ControlSilent { waited: wait }));
    }

    // The tasks.
    let shared = Arc::new(Mutex::new(SharedHealth::default()));
    let (stop_bridges, bridges_stop) = watch::channel(false);
    let handles_task = tokio::spawn(tasks::handles(
        jr3,
        [
            jr3_node(&config, Side::Left),
            jr3_node(&config, Side::Right),
        ],
        HandleForceEstimator::new(convert::handle_config(&config)),
        driver.handle,
        Arc::clone(&shared),
        bridges_stop.clone(),
    ));
    let laser_driver = laser.abort_handle();
    let laser_task = tokio::spawn(
        tasks::feet(
            laser,
            tracker,
            driver.feet,
            Arc::clone(&shared),
            started,
            bridges_stop.clone(),
        )
        .instrument(tracing::info_span!("laser", path = %device.display())),
    );
    let mut background = vec![tokio::spawn(tasks::odometry(
        bus.clone(),
        drive_ids,
        driver.odometry,
        Arc::clone(&shared),
        bridges_stop.clone(),
    ))];
    for (index, opener, interface) in [
        (0, &drive_opener, &drives_if),
        (1, &sensor_opener, &sensors_if),
    ] {
        if index == 1 && same_bus {
            break;
        }
        match opener.open(true) {
            Ok(endpoint) => background.push(tokio::spawn(tasks::bus_monitor(
                endpoint,
                index,
                same_bus,
                Arc::clone(&shared),
            ))),
            Err(error) => tracing::warn!(
                interface = %interface,
                error = %crate::error_chain(&error),
                "cannot open the bus-load monitor: the summary shows no load for this bus"
            ),
        }
    }

    // Every device's data must flow before the safety monitor leaves Starting: the drives'
    // TPDOs answer the control loop's SYNCs, the JR3 samples the sensor bus's, the laser scans.
    let missing = || {
        let s = tasks::lock(&shared);
        let drive = |side: Side, node: u8| {
            bus.feedback(drive_ids[side.index()]).is_none().then(|| {
                format!(
                    "drive {} (node {node} on {drives_if}): no TPDO feedback",
                    side.name()
                )
            })
        };
        let jr3 = |side: Side, node: u8| {
            s.jr3[side.index()].latest.is_none().then(|| {
                format!(
                    "jr3 {} (node {node} on {sensors_if}): no sample",
                    side.name()
                )
            })
        };
        drive(Side::Left, config.drives.left.node)
            .or_else(|| drive(Side::Right, config.drives.right.node))
            .or_else(|| jr3(Side::Left, config.jr3.left.node))
            .or_else(|| jr3(Side::Right, config.jr3.right.node))
            .or_else(|| {
                s.laser_last_scan
                    .is_none()
                    .then(|| format!("laser {}: no scan", device.display()))
            })
    };
    let flowing = step("data flow", async {
        // At least as long as the safety monitor would wait before calling a device stale
        // (a slow machine, e.g. the vcan VM, is given its slowed bounds).
        let stale_bounds = [
            config.drives.left.feedback_timeout_ms,
            config.drives.right.feedback_timeout_ms,
            config.safety.jr3_stale_ms,
            config.safety.laser_stale_ms,
        ];
        let stale = Duration::from_millis(stale_bounds.into_iter().max().unwrap_or(0));
        let wait = Duration::from_secs(2).max(period * 50).max(stale)
            + config.laser.model.scan_period() * 3;
        let deadline = now() + wait;
        loop {
            match missing() {
                None => return Ok(()),
                Some(what) if now() >= deadline => {
                    return Err(StartupError::NoData { what, waited: wait });
                }
                Some(_) => tokio::time::sleep(period.max(Duration::from_millis(1))).await,
            }
        }
    })
    .await;
    if let Err(error) = flowing {
        let _ = stop_bridges.send(true);
        control.request_shutdown();
        let _ = bus.shutdown();
        handles_task.abort();
        laser_task.abort();
        for task in &background {
            task.abort();
        }
        return Err(error);
    }

    let notifier = match Notifier::from_env() {
        Ok(notifier) => notifier,
        Err(error) => {
            tracing::warn!(error = %crate::error_chain(&error), "systemd notification socket unusable");
            None
        }
    };
    let monitor = SafetyMonitor::new(SafetyConfig::from_config(&config));
    let (status_tx, status) = watch::channel(StatusDocument::new(started, &monitor, now(), None));
    let (records, _) = broadcast::channel(CYCLE_RECORDS_CAPACITY);
    // Flight recorder: both buses, the cycle records, the snapshots.
    if let Some(r) = &recorder {
        r.start_sources(
            &drive_opener,
            (!same_bus).then_some(&sensor_opener),
            records.subscribe(),
            snapshots,
        );
    }
    let (safety, safety_rx) = mpsc::channel(4);
    let safety_task = tokio::spawn(tasks::safety(tasks::SafetyTask {
        monitor,
        bus: bus.clone(),
        drive_ids,
        control: control.clone(),
        reports: driver.reports,
        shared: Arc::clone(&shared),
        status: status_tx,
        notifier: notifier.clone(),
        started,
        period,
        commands: safety_rx,
        recorder: recorder.as_ref().map(|r| r.event_tap()),
    }));
    background.push(tokio::spawn(tasks::diagnostics(
        DiagnosticsLog::new(driver.diagnostics),
        records.clone(),
        Arc::clone(&shared),
        [config.buses.drives.bitrate, config.buses.sensors.bitrate],
        Duration::from_millis(config.diagnostics.summary_interval_ms),
    )));
    if config.status.enabled {
        // The socket's one state-changing request, clear-fault, goes to the safety task.
        let (requests, mut requests_rx) = mpsc::channel(1);
        let forward = safety.clone();
        background.push(tokio::spawn(async move {
            while let Some(crate::StatusRequest::ClearFault(reply)) = requests_rx.recv().await {
                let _ = forward.send(SafetyCommand::ClearFault(reply)).await;
            }
        }));
        match StatusServer::bind(&config.status.path, config.status.group.as_deref()).and_then(
            |server| server.accept_requests(requests, config.status.control_group.as_deref()),
        ) {
            Ok(server) => {
                tracing::info!(path = %server.path().display(), "status socket");
                background.push(tokio::spawn(server.serve(status.clone())));
            }
            Err(e) => {
                control.request_shutdown();
                let robot = RunningRobot {
                    config,
                    started,
                    bus,
                    bus_task,
                    control,
                    control_loop: Some(loop_handle),
                    status,
                    records,
                    safety,
                    safety_task,
                    stop_bridges,
                    handles_task,
                    laser_task,
                    laser_driver,
                    background,
                    notifier: None,
                    shared,
                    drive_opener,
                    recorder,
                };
                let _ = robot.shutdown().await;
                return Err(StartupError::Status(e));
            }
        }
    }
    if let Some(notifier) = &notifier {
        match watchdog_from_env() {
            Ok(Some(watchdog)) => {
                let feeder = WatchdogFeeder::new(notifier.clone(), watchdog, counters.progress());
                tracing::info!(interval = ?feeder.interval(), "feeding the systemd watchdog while the control thread meets its deadlines");
                background.push(tokio::spawn(feeder.run()));
            }
            Ok(None) => {}
            Err(error) => {
                tracing::warn!(error = %crate::error_chain(&error), "WATCHDOG_USEC unusable")
            }
        }
        if let Err(error) = notifier.ready() {
            tracing::warn!(error = %crate::error_chain(&error), "READY=1 not sent");
        }
    }
    tracing::info!(
        took_ms = now().saturating_duration_since(started).as_secs_f64() * 1e3,
        "rollator running: disarmed until both handles are gripped"
    );
    Ok(RunningRobot {
        config,
        started,
        bus,
        bus_task,
        control,
        control_loop: Some(loop_handle),
        status,
        records,
        safety,
        safety_task,
        stop_bridges,
        handles_task,
        laser_task,
        laser_driver,
        background,
        notifier,
        shared,
        drive_opener,
        recorder,
    })
}

impl RunningRobot {
    /// The newest status: safety state, devices, the last health summary (what `rollator
    /// status` shows), updated at least every 100 ms and at each safety state change.
    pub fn status(&self) -> watch::Receiver<StatusDocument> {
        self.status.clone()
    }

    /// Every control cycle's record from now on (input, report, timing); a subscriber that
    /// lags more than [`CYCLE_RECORDS_CAPACITY`] records behind loses the oldest
    /// (`RecvError::Lagged` says how many).
    pub fn cycle_records(&self) -> broadcast::Receiver<CycleRecord> {
        self.records.subscribe()
    }

    /// The control thread's requests (arm, disarm, ...): for tests and tools; the safety
    /// monitor is the one that arms.
    pub fn runtime_control(&self) -> &RuntimeControl {
        &self.control
    }

    /// The drive bus's master (status, feedback).
    pub fn drive_bus(&self) -> &BusHandle {
        &self.bus
    }

    /// The drive bus's status now.
    pub fn drive_status(&self) -> BusStatus {
        self.bus.status()
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &RobotConfig {
        &self.config
    }

    /// The flight recorder (`None` when `recorder.enabled` is off).
    pub fn recorder(&self) -> Option<&crate::recorder::FlightRecorder> {
        self.recorder.as_deref()
    }

    /// Asks the safety monitor to leave a latched fault stop (refused while the stop runs or
    /// the cause is still there); the robot is then disarmed and arms only by a new grip.
    pub async fn clear_fault(&self) -> Result<(), crate::ClearRefused> {
        let (reply, answer) = oneshot::channel();
        if self
            .safety
            .send(SafetyCommand::ClearFault(reply))
            .await
            .is_err()
        {
            return Err(crate::ClearRefused::NotFaulted(SafetyState::Stopped));
        }
        answer
            .await
            .unwrap_or(Err(crate::ClearRefused::NotFaulted(SafetyState::Stopped)))
    }

    /// Controlled stop, drives disabled, NMT stop, then everything else; returns within
    /// `safety.stop_timeout_ms` plus a few seconds.
    pub async fn shutdown(mut self) -> Result<ShutdownReport, RobotError> {
        let begun = now();
        tracing::info!("shutting down: controlled stop");
        if let Some(notifier) = &self.notifier {
            let _ = notifier.stopping();
        }
        // 1. The controlled stop, through the safety monitor (which then stays put).
        let stop_bound =
            Duration::from_millis(self.config.safety.stop_timeout_ms) + Duration::from_secs(1);
        let (reply, answer) = oneshot::channel();
        let outcome = if self.safety.send(SafetyCommand::Stop(reply)).await.is_ok() {
            tokio::time::timeout(stop_bound, answer)
                .await
                .ok()
                .and_then(Result::ok)
        } else {
            None
        };
        let (stop, safety_state) = match outcome {
            Some(StopOutcome { stop, state }) => (stop, state),
            None => {
                tracing::warn!("the safety monitor did not confirm the stop in time");
                (None, SafetyState::Stopping)
            }
        };
        self.safety_task.abort();
        // 2. Disarmed (a no-op after the stop) and the drives off while the cycle still runs.
        self.control.disarm();
        let _ = self.bus.disable_all();
        let enable_timeout = Duration::from_millis(
            self.config
                .drives
                .left
                .enable_timeout_ms
                .max(self.config.drives.right.enable_timeout_ms),
        );
        let disabled = tokio::time::timeout(
            enable_timeout,
            self.bus.wait_for(|s| {
                s.drives.iter().all(|d| {
                    d.state != Some(rollator_canopen::cia402::DriveState::OperationEnabled)
                })
            }),
        )
        .await;
        let drives_disabled = matches!(disabled, Ok(Ok(_)));
        // 3. The master's shutdown: disable, NMT stop, quiet (it needs the writer's cycles).
        let _ = self.bus.shutdown();
        let master = tokio::time::timeout(Duration::from_secs(2), &mut self.bus_task).await;
        let master_stopped = matches!(master, Ok(Ok(Ok(()))));
        if !master_stopped {
            tracing::warn!(
                ?master,
                "the CANopen master did not finish its shutdown in time"
            );
            self.bus_task.abort();
        }
        // NMT Stop to both drives: no PDO is processed any more, SDO and heartbeats stay.
        let nmt_stopped = self.nmt_stop().await;
        // 4. The control loop.
        let (cycles, overruns) = match self.control_loop.take() {
            Some(handle) => stop_loop(handle, &self.control).await?,
            None => (0, 0),
        };
        // 5. The sensors.
        let _ = self.stop_bridges.send(true);
        if let Ok(Ok(drivers)) =
            tokio::time::timeout(Duration::from_secs(1), &mut self.handles_task).await
        {
            for mut driver in drivers {
                let _ = tokio::time::timeout(Duration::from_millis(200), driver.stop()).await;
            }
        }
        if let Ok(Ok(laser)) =
            tokio::time::timeout(Duration::from_secs(1), &mut self.laser_task).await
        {
            let _ = tokio::time::timeout(Duration::from_secs(1), laser.shutdown()).await;
        }
        for task in self.background.drain(..) {
            task.abort();
        }
        // Flight recorder: the shutdown's recording, with the stop and the drives' NMT stop.
        let recording = match &self.recorder {
            Some(r) => r.finish("shutdown").await,
            None => None,
        };
        let took = now().saturating_duration_since(begun);
        let report = ShutdownReport {
            stop,
            safety_state,
            drives_disabled,
            master_stopped,
            nmt_stopped,
            cycles,
            overruns,
            took,
            recording,
        };
        tracing::info!(?report, "rollator stopped");
        Ok(report)
    }

    async fn nmt_stop(&self) -> bool {
        use rollator_can::CanTransport;
        let Ok(mut endpoint) = self.drive_opener.open(false) else {
            tracing::error!(
                "cannot open the drive bus for NMT Stop: the drives stay operational (disabled)"
            );
            return false;
        };
        let mut sent = true;
        for side in Side::BOTH {
            let frame = rollator_canopen::NmtFrame {
                command: rollator_canopen::NmtCommand::Stop,
                target: rollator_canopen::NmtTarget::Node(node_of(&self.config, side)),
            }
            .encode();
            if let Err(error) = endpoint.send(&frame).await {
                tracing::error!(error = %crate::error_chain(&error), drive = side.name(), "NMT Stop not sent");
                sent = false;
            }
        }
        sent
    }

    /// Runs until SIGINT or SIGTERM, then [`RunningRobot::shutdown`].
    pub async fn run_until_signal(self) -> Result<ShutdownReport, RobotError> {
        use tokio::signal::unix::{SignalKind, signal};
        let mut terminate = signal(SignalKind::terminate()).map_err(RobotError::Signals)?;
        let mut interrupt = signal(SignalKind::interrupt()).map_err(RobotError::Signals)?;
        tokio::select! {
            _ = terminate.recv() => tracing::info!("SIGTERM"),
            _ = interrupt.recv() => tracing::info!("SIGINT"),
        }
        self.shutdown().await
    }

    /// The in-process stand-in for the process being killed (SIGKILL), for the simulator's
    /// fault matrix: every task of the program (the CANopen master, the safety monitor, the
    /// bridges, the JR3 and SCIP drivers, diagnostics, the flight recorder) and the
    /// virtual-time control loop are cancelled at once, with no stop sequence: no stop, no
    /// disable, no NMT Stop, no QT, nothing written; the program's bus endpoints and the
    /// laser's port close when the runtime drops the cancelled tasks. The drives then stop by
    /// their own watchdog on the master's lost heartbeat. The real-time control thread cannot
    /// be killed in process: it is asked to stop and ends after its current cycle. The real
    /// signals are tested on the `rollator run` binary (tests/tests/vcan_robot.rs).
    pub fn kill(mut self) {
        if let Some(LoopHandle::Task(task)) = &self.control_loop {
            task.abort();
        }
        self.control.request_shutdown();
        self.bus_task.abort();
        self.safety_task.abort();
        self.handles_task.abort();
        self.laser_task.abort();
        self.laser_driver.abort();
        for task in self.background.drain(..) {
            task.abort();
        }
        if let Some(recorder) = &self.recorder {
            recorder.stop();
        }
        // A real-time thread ends on its own (it was asked to); joined elsewhere, as waiting
        // for it here would be more than a killed process does.
        if let Some(LoopHandle::Thread(thread)) = self.control_loop.take() {
            std::thread::spawn(move || drop(thread));
        }
    }

    /// How long the program has been running.
    pub fn uptime(&self) -> Duration {
        now().saturating_duration_since(self.started)
    }

    /// The newest health summary, if one was made yet.
    pub fn last_summary(&self) -> Option<crate::HealthSummary> {
        tasks::lock(&self.shared).summary.clone()
    }
}

impl Drop for RunningRobot {
    fn drop(&mut self) {
        self.control.request_shutdown();
        self.safety_task.abort();
        self.handles_task.abort();
        self.laser_task.abort();
        for task in &self.background {
            task.abort();
        }
    }
}

async fn stop_loop(handle: LoopHandle, control: &RuntimeControl) -> Result<(u64, u64), RobotError> {
    match handle {
        LoopHandle::Thread(thread) => {
            let joined = tokio::task::spawn_blocking(move || thread.shutdown())
                .await
                .map_err(RobotError::ControlTask)?;
            let (cycle, _sink) = joined.map_err(RobotError::ControlThread)?;
            Ok((cycle.cycles(), cycle.overruns()))
        }
        LoopHandle::Task(task) => {
            control.request_shutdown();
            let (cycle, _sink) = task.await.map_err(RobotError::ControlTask)?;
            Ok((cycle.cycles(), cycle.overruns()))
        }
    }
}
