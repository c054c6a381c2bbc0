//! The full-stack simulator's world: every device of a robot configuration emulated on the
//! wire, the robot moved by its emulated wheels, and the user in the handles and in the laser's
//! scans, on one clock with the robot program.
//!
//! `rollator sim` runs the unchanged robot program against it; tests and the fault matrix use
//! the same pieces:
//! * [`Devices::start`] starts two CiA 402 drive emulators on the drive bus, two JR3 emulators
//!   on the sensor bus and the laser emulator on a pty behind `laser.device`, with the node
//!   ids, interfaces and path of a [`rollator_robot::RobotConfig`], on the in-process bus with
//!   bit timing or on SocketCAN; each emulator's handle is there for fault injection.
//! * A scenario's `[[fault]]` entries are carried out during [`run::run`] on those handles,
//!   the buses, the world ([`WorldHandle::set_overrides`]: the user out of view, hands off,
//!   leaning on a handle) and the program's control loop; [`matrix`] measures what the robot
//!   did about each (the fault matrix of `rollator faults`).
//! * [`World`] steps the physics at 1 kHz on tokio's clock: the robot's pose from the wheels'
//!   actual motion, the user ([`rollator_sim::HumanModel`]) walking, pushing, stumbling, their
//!   hands in the JR3 sensors through the handles' geometry ([`HandleGeometry`]), their legs in
//!   the laser's scans; [`WorldHandle`] tells it when the robot is up and armed (the user grips
//!   the handles, the scenario starts) and gives the true [`Timeline`].
//!
//! ```no_run
//! use rollator_robot::RobotConfig;
//! use rollator_sim::Scenario;
//! use rollator_world::{DeviceOptions, Devices, World, WorldSetup};
//!
//! # async fn run() -> Result<(), Box<dyn std::error::Error>> {
//! let scenario = Scenario::load("sim/scenarios/paper-fig4.toml".as_ref())?;
//! let mut config = RobotConfig::example();
//! config.buses.drives.transport = rollator_robot::Transport::Virtual;
//! config.buses.sensors.transport = rollator_robot::Transport::Virtual;
//! config.laser.device = std::env::temp_dir().join("rollator-laser");
//! let world = World::new(WorldSetup::new(&scenario, &config));
//! let devices = Devices::start(&config, &DeviceOptions::default(), world.laser_view())?;
//! let world = world.spawn(&devices);
//! // ... a CANopen master on devices.drive_bus(), JR3 drivers on devices.sensor_bus(), the
//! // SCIP driver on config.laser.device ...
//! world.startup_complete(); // the user grips the handles
//! devices.drive(rollator_robot::Side::Left).stop_heartbeats(true); // a fault
//! # Ok(()) }
//! ```

#![warn(missing_docs)]

mod devices;
mod handles;
pub mod host;
mod inject;
pub mod matrix;
mod report;
pub mod run;
pub mod setup;
pub mod tap;
mod world;

pub use devices::{
    DeviceBus, DeviceOptions, Devices, DevicesError, Endpoint, EndpointError, laser_model,
};
pub use handles::{HandInput, HandleGeometry, HandleMount};
pub use inject::{InjectedFault, ProgramEnd, needs_virtual_bus};
pub use report::{
    BusRecord, BusReport, CycleObservation, FullStackReport, HostRecord, RunRecord, SafetyMark,
    Spread, StreamIds, StreamReport,
};
pub use setup::{BaseConfig, BusChoice, SetupError};
pub use world::{Overrides, Timeline, TrueState, UserPhase, World, WorldHandle, WorldSetup};
