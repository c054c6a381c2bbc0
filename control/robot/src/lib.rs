//! The robot program of the active rollator, as a library: everything `rollator run` does,
//! written so that tests and the full-stack simulator drive the same code as the robot.
//!
//! This is the only crate that depends on every driver and on the control runtime; the
//! `rollator` binary is a thin shell around it. Its parts:
//! * **the program** ([`start`] -> [`RunningRobot`]): start-up in order (buses, bus budget,
//!   drives, JR3 sensors, laser, feet tracker, control thread), the bridges from the drivers
//!   to the control thread, the safety monitor's task, diagnostics, the status socket and
//!   `sd_notify`, and the controlled [`RunningRobot::shutdown`]. A [`Platform`] says where the
//!   devices are: SocketCAN and the real-time thread on the robot ([`Platform::hardware`]), the
//!   in-process bus and tokio's (paused) clock in the simulator and the tests:
//!
//!   ```no_run
//!   # async fn run() -> Result<(), Box<dyn std::error::Error>> {
//!   use rollator_robot::{Platform, RobotConfig};
//!   let config = RobotConfig::load("/etc/rollator/rollator.toml".as_ref())?;
//!   let robot = rollator_robot::start(config, Platform::hardware()).await?;
//!   let mut status = robot.status(); // safety state, devices, the last health summary
//!   println!("{}", status.borrow_and_update().safety.state);
//!   let report = robot.run_until_signal().await?; // SIGINT/SIGTERM: controlled stop
//!   assert!(report.master_stopped);
//!   # Ok(()) }
//!   ```
//! * **logging** ([`logging::init`]): text, JSON lines or the journal, `RUST_LOG` filters;
//! * **the configuration file** ([`RobotConfig`]): one TOML file for buses, drives, JR3
//!   sensors, laser, feet tracker, controller, control thread, safety limits, diagnostics and
//!   the status socket, checked before anything moves, every refusal naming its key; the
//!   commented example is `control/robot/rollator.toml`;
//! * **the safety monitor** ([`SafetyMonitor`]), a state machine without I/O or clock above the
//!   controller (`Starting -> Disarmed -> Armed -> Stopping -> Stopped / Fault`), fed plain
//!   [`HealthSnapshot`]s and answering with [`Request`]s to the control thread and the drives;
//! * **the health summary** ([`HealthAggregator`] -> [`HealthSummary`]): one log line and one
//!   JSON object every few seconds, from a bounded-memory latency histogram;
//! * **the status socket** ([`StatusServer`], [`read_status`]): the running program's state
//!   for `rollator status`;
//! * [`convert`]: the one module that turns this crate's types into the drivers', the
//!   controller's and the runtime's configurations and reports.
//!
//! (Called the *safety monitor*, never "supervisor": the invariance supervisor of the control
//! core has that name.)
//!
//! # Example
//! ```
//! use std::time::{Duration, Instant};
//! use rollator_robot::{
//!     ControlRequest, HealthSnapshot, Request, RobotConfig, SafetyConfig, SafetyMonitor,
//!     SafetyState, Side,
//! };
//! use rollator_time::Machine;
//!
//! let config = RobotConfig::parse(
//!     &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/rollator.toml")).unwrap(),
//!     "rollator.toml",
//! )?;
//! assert_eq!(config.drives.left.node, 1);
//!
//! let t0 = Instant::now();
//! let mut monitor = SafetyMonitor::new(SafetyConfig::from_config(&config));
//! // Everything healthy and enabled, the user's feet tracked, both hands on the handles.
//! let mut health = HealthSnapshot::default();
//! let fresh = |h: &mut HealthSnapshot, now: Instant| {
//!     for side in Side::BOTH {
//!         let d = h.drive_mut(side);
//!         (d.enabled, d.heartbeat_alive, d.last_feedback) = (true, true, Some(now));
//!         let j = h.jr3_mut(side);
//!         (j.zeroed, j.last_sample, j.vertical_force_n) = (true, Some(now), -30.0);
//!     }
//!     h.laser.last_scan = Some(now);
//!     (h.feet.tracked, h.feet.last_estimate) = (true, Some(now));
//!     h.control.last_cycle = Some(now);
//! };
//! fresh(&mut health, t0);
//! monitor.handle_input(&health, t0);
//! monitor.startup_complete(t0);
//! // A grip that was there before the robot was ready does not arm: let go, grip again.
//! for side in Side::BOTH { health.jr3_mut(side).vertical_force_n = 0.0; }
//! monitor.handle_input(&health, t0);
//! let mut now = t0;
//! for side in Side::BOTH { health.jr3_mut(side).vertical_force_n = -30.0; }
//! while now < t0 + Duration::from_millis(1100) {
//!     now += Duration::from_millis(10);
//!     fresh(&mut health, now);
//!     monitor.handle_input(&health, now);
//! }
//! assert_eq!(monitor.state(), SafetyState::Armed);
//! let requests: Vec<Request> = std::iter::from_fn(|| monitor.poll_transmit()).collect();
//! assert!(requests.contains(&Request::Control(ControlRequest::Arm)));
//! # Ok::<(), rollator_robot::ConfigError>(())
//! ```

#![warn(missing_docs)]

pub mod async_runtime;
mod config;
pub mod convert;
mod safety;
mod status;
mod summary;

pub use config::{
    AfterStop, AsyncRuntime, Buses, CanBus, ConfigError, ConfigSummary, ControlThread, Diagnostics,
    Drive, Drives, FEET_REGION_MARGIN_M, FlightRecorderConfig, Jr3Mode, Jr3Sensor, Jr3Sensors,
    Laser, LaserModel, LaserMount, LogFormat, REFERENCE_FEET_TIMEOUT_S, REFERENCE_OVERRIDES,
    REFERENCE_QUICK_STOP_MPS2, REQUIRED_KEYS, RobotConfig, SafetyLimits, StatusSocket, Transport,
    UNSET_BY_DEFAULT, VelocityMode, VelocityUnit, defaults_toml,
};
pub use safety::{
    ArmingReadiness, Bus, BusHealth, BusState, ClearRefused, ControlRequest, ControlThreadHealth,
    DriveHealth, DriveRequest, FAULT_RESET_GRACE, Fault, FaultReport, FeetHealth, HealthSnapshot,
    Jr3Health, LaserHealth, MAX_COUNTER_GAPS, Request, SafetyConfig, SafetyEvent, SafetyMonitor,
    SafetyState, Side, StopCause, StopKind,
};
pub use status::{
    CLEAR_FAULT_REQUEST, DevicesStatus, DriveStatus, FaultStatus, Jr3Status, REQUEST_TIMEOUT,
    RequestAnswer, STATUS_PROTOCOL, SafetyStatus, StatusDocument, StatusError, StatusRequest,
    StatusServer, read_status, request_clear_fault,
};
pub use summary::{
    ControllerMode, CycleSample, Device, DeviceCounters, DeviceSummary, FeetSummary,
    HealthAggregator, HealthSummary, LatencyHistogram, Spread,
};
pub mod logging;
pub mod notify;
pub mod preflight;
mod program;
pub mod recorder;

pub use program::{
    AnySender, BusPort, BusTransportError, CYCLE_RECORDS_CAPACITY, ControlLoop, InterfaceProblem,
    LaserPort, Platform, ProgramSink, RobotError, RobotSink, RunningRobot, ShutdownReport,
    StartupError, StopReport, start,
};
pub use recorder::{FlightRecorder, LaserOpener, RecorderError, Recording, RecordingSummary};

/// An error with its sources, `: `-separated, for a log line or a message to a person.
pub fn error_chain(error: &(dyn std::error::Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let next = cause.to_string();
        if !text.contains(&next) {
            text.push_str(": ");
            text.push_str(&next);
        }
        source = cause.source();
    }
    text
}
