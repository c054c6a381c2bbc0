//! The robot's configuration file: one TOML file for buses, drives, JR3 sensors, laser, feet
//! tracker, controller, control thread, safety limits, diagnostics and the status socket.
//!
//! [`RobotConfig::load`] reads, parses and checks a file; nothing moves before it has
//! succeeded. Every refusal names the key: unknown keys by their dotted path, bad values and
//! failed cross-checks by the key to change (`drives.left.node: 0 is not a CANopen node id
//! (1..=127)`). [`RobotConfig::example`] is the reference robot, [`defaults_toml`] renders it
//! as the output of `rollator config defaults` (parseable back).
//!
//! # Defaults, and the keys without one
//! Every key has a default except those that bind the program to *this* robot's hardware, where
//! a default that happens to fit the wrong robot would move it wrongly rather than fail to
//! start (see [`REQUIRED_KEYS`]): the CAN interface names (a default `can0` would bind to
//! whichever adapter the kernel enumerated first), each drive's node id and sign (swapped ids or
//! a wrong sign turn the robot the wrong way, and no start-up check can tell), each JR3
//! sensor's node id and mounting geometry (a mirrored mount inverts the driving force), and the
//! laser's device, model and mount pose (the mount offset moves the safe band).
//!
//! # Keys owned by other sections
//! `[controller]` takes the keys of [`rollator_control::ControllerConfig`] and `[feet]` those of
//! [`rollator_feet_tracking::FeetTrackerConfig`], except the quantities that one section of
//! this file owns for every part of the program: `controller.control_period` is
//! `control_thread.period_us`, `controller.drive` is `drives.wheel_radius_m`,
//! `drives.track_width_m` and `drives.max_wheel_speed_rad_s`, and `feet.laser` is
//! `laser.mount`. Writing them in `[controller]` or `[feet]` is refused with the key to use.

pub(crate) mod error;
mod render;
mod validate;

use std::path::{Path, PathBuf};

use rollator_control::ControllerConfig;
use rollator_feet_tracking::FeetTrackerConfig;
use serde::{Deserialize, Serialize};

pub use error::ConfigError;
pub use render::defaults_toml;
pub use validate::ConfigSummary;

/// How far inside `controller.distance.d_min` the feet tracker's region must reach
/// (`feet.region_of_interest.x_max_m` at least this minus `d_min`), m: a user held at the band's
/// near edge has the centres of their legs there, and the tracker's scatter of a leg's centre
/// (a few millimetres) and the robot's overshoot of the band (millimetres) must not take them
/// out of it.
pub const FEET_REGION_MARGIN_M: f64 = 0.05;

/// Keys without a default: a file must set each of them (see the module docs for why).
pub const REQUIRED_KEYS: &[&str] = &[
    "buses.drives.interface",
    "buses.sensors.interface",
    "drives.left.node",
    "drives.left.sign",
    "drives.right.node",
    "drives.right.sign",
    "jr3.left.node",
    "jr3.left.position_m",
    "jr3.left.rotation_rpy_rad",
    "jr3.right.node",
    "jr3.right.position_m",
    "jr3.right.rotation_rpy_rad",
    "laser.device",
    "laser.model",
    "laser.mount",
];

/// `controller.estimator.feet_timeout` of the reference robot: 2.5 scans of its URG-04LX
/// (the controller's own default of 0.1 s suits a faster feet sensor, and is refused with a
/// 10 Hz laser).
pub const REFERENCE_FEET_TIMEOUT_S: f64 = 0.25;

/// Keys whose value in the reference robot ([`RobotConfig::example`], `rollator config
/// defaults`) is not the default of the type that owns the key, with why.
pub const REFERENCE_OVERRIDES: &[(&str, &str)] = &[
    (
        "drives.quick_stop_mps2",
        "the most its user may be decelerated by a quick stop, about 0.3 g; the drives' 0x6085 is written below it",
    ),
    (
        "controller.estimator.feet_timeout",
        "the controller's default 0.1 s is for a faster feet sensor; with the URG-04LX's 10 scans/s it must be at least 0.15 s",
    ),
];

/// `drives.quick_stop_mps2` of the reference robot, m/s².
pub const REFERENCE_QUICK_STOP_MPS2: f64 = 3.0;

/// Keys that are not set by default (absent means "not used" or "derived"), with what absence
/// means; `rollator config defaults` lists them in its header.
pub const UNSET_BY_DEFAULT: &[(&str, &str)] = &[
    (
        "drives.<side>.motor_rated_torque_nm",
        "torque feedback stays in per mille of the rated torque",
    ),
    (
        "drives.quick_stop_mps2",
        "no bound of the robot's own: each drive keeps its 0x6085 (or drives.<side>.quick_stop_deceleration)",
    ),
    (
        "drives.<side>.quick_stop_deceleration",
        "the drive keeps its own 0x6085 quick stop deceleration (or drives.quick_stop_mps2 sets it)",
    ),
    (
        "laser.steps",
        "[first, last] step; absent: the model's whole measuring range",
    ),
    (
        "laser.stall_timeout_ms",
        "three scan periods plus laser.reply_timeout_ms",
    ),
    (
        "control_thread.cpu",
        "the control thread may run on any CPU",
    ),
    (
        "status.group",
        "the socket keeps the program's own group (mode 0660 still applies)",
    ),
    (
        "status.control_group",
        "only root and the program's own user may clear a fault over the socket",
    ),
];

/// The whole robot: what `rollator run --config FILE` reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// The two CAN buses.
    pub buses: Buses,
    /// The CANopen network of the two wheel drives (master, geometry, each drive).
    pub drives: Drives,
    /// The two JR3 force/torque sensors under the handles.
    pub jr3: Jr3Sensors,
    /// The rear laser that sees the user's legs.
    pub laser: Laser,
    /// The feet tracker: the keys of [`FeetTrackerConfig`] except `laser` (= `laser.mount`).
    #[serde(default)]
    pub feet: FeetTrackerConfig,
    /// The controller: the keys of [`ControllerConfig`] except `control_period`
    /// (= `control_thread.period_us`) and `drive` (= `drives.wheel_radius_m`,
    /// `drives.track_width_m`, `drives.max_wheel_speed_rad_s`).
    #[serde(default)]
    pub controller: ControllerConfig,
    /// The hard-deadline control thread.
    #[serde(default)]
    pub control_thread: ControlThread,
    /// The runtime of the program's asynchronous side (drivers, master, safety monitor).
    #[serde(default)]
    pub async_runtime: AsyncRuntime,
    /// The safety monitor's limits: arming, stopping, and each fault's detection bound.
    #[serde(default)]
    pub safety: SafetyLimits,
    /// Logging and the periodic health summary.
    #[serde(default)]
    pub diagnostics: Diagnostics,
    /// The local status socket that `rollator status` reads.
    #[serde(default)]
    pub status: StatusSocket,
    /// The flight recorder: the last seconds of every bus, the laser, the cycles and the
    /// safety events, written on every stop, fault and shutdown.
    #[serde(default)]
    pub recorder: FlightRecorderConfig,
}

impl RobotConfig {
    /// Reads, parses and checks the file at `path`.
    pub fn load(path: &Path) -> Result<RobotConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks a configuration; `origin` names it in errors (a path, `<stdin>`).
    pub fn parse(text: &str, origin: &str) -> Result<RobotConfig, ConfigError> {
        let mut config = validate::parse(text, origin)?;
        crate::convert::fill_derived(&mut config);
        config
            .check()
            .map_err(|e| e.into_config_error(origin, None))?;
        Ok(config)
    }

    /// This configuration as a TOML file that [`RobotConfig::parse`] reads back (in the layout
    /// of `rollator config defaults`), e.g. to hand a program a configuration made in code.
    pub fn to_toml(&self) -> String {
        render::render(self)
    }

    /// Checks every value and every cross-check (node ids per bus, JR3 ids against the
    /// CANopen function codes, band, bus budgets, periods against each other, the controller's
    /// and the tracker's own validation); touches no device. The error names the key to change.
    pub fn validate(&self) -> Result<ConfigSummary, ConfigError> {
        let mut config = self.clone();
        crate::convert::fill_derived(&mut config);
        config
            .check()
            .map_err(|e| e.into_config_error("configuration", None))
    }

    /// The reference robot: every default, the hardware keys of [`REQUIRED_KEYS`] as the
    /// repository's example file sets them, and the keys of [`REFERENCE_OVERRIDES`] (`can-drives` drives, `can-sensors` sensors (the udev names), drives 1 and 2 with
    /// the right one mirrored, JR3 sensors 11 and 12, a URG-04LX on `/dev/rollator/laser-feet`).
    pub fn example() -> RobotConfig {
        let mut config = RobotConfig {
            buses: Buses {
                drives: CanBus::new("can-drives"),
                sensors: CanBus::new("can-sensors"),
            },
            drives: Drives {
                master_node: defaults::master_node(),
                master_heartbeat_ms: defaults::master_heartbeat_ms(),
                mode: VelocityMode::default(),
                wheel_radius_m: defaults::wheel_radius_m(),
                track_width_m: defaults::track_width_m(),
                max_wheel_speed_rad_s: defaults::max_wheel_speed_rad_s(),
                velocity_time_constant_s: defaults::velocity_time_constant_s(),
                quick_stop_mps2: None,
                quick_stop_tracking_margin: defaults::quick_stop_tracking_margin(),
                left: Drive::new(1, 1),
                right: Drive::new(2, -1),
            },
            jr3: Jr3Sensors {
                mode: Jr3Mode::default(),
                async_period_us: defaults::jr3_async_period_us(),
                cutoff_hz: defaults::jr3_cutoff_hz(),
                ack_timeout_ms: defaults::jr3_ack_timeout_ms(),
                settle_before_zero_ms: defaults::jr3_settle_before_zero_ms(),
                near_saturation_counts: defaults::jr3_near_saturation_counts(),
                deadband_force_n: defaults::jr3_deadband_force_n(),
                deadband_moment_nm: defaults::jr3_deadband_moment_nm(),
                // Left sensor upside down (rolled half a turn about x), right one aligned.
                left: Jr3Sensor {
                    node: 11,
                    position_m: [-0.2, 0.25, 0.9],
                    rotation_rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
                },
                right: Jr3Sensor {
                    node: 12,
                    position_m: [-0.2, -0.25, 0.9],
                    rotation_rpy_rad: [0.0, 0.0, 0.0],
                },
            },
            laser: Laser {
                device: PathBuf::from("/dev/rollator/laser-feet"),
                model: LaserModel::Urg,
                mount: LaserMount {
                    x_m: 0.0,
                    y_m: 0.0,
                    yaw_rad: std::f64::consts::PI,
                },
                steps: None,
                cluster: defaults::laser_cluster(),
                reply_timeout_ms: defaults::laser_reply_timeout_ms(),
                stall_timeout_ms: None,
            },
            feet: FeetTrackerConfig::default(),
            controller: ControllerConfig::default(),
            control_thread: ControlThread::default(),
            async_runtime: AsyncRuntime::default(),
            safety: SafetyLimits::default(),
            diagnostics: Diagnostics::default(),
            status: StatusSocket::default(),
            recorder: FlightRecorderConfig::default(),
        };
        // The controller's default (0.1 s) suits a feet sensor faster than the URG-04LX's 10 Hz.
        config.controller.estimator.feet_timeout = REFERENCE_FEET_TIMEOUT_S;
        config.drives.quick_stop_mps2 = Some(REFERENCE_QUICK_STOP_MPS2);
        crate::convert::fill_derived(&mut config);
        config
    }

    /// The control period (`control_thread.period_us`): the controller's period, the SYNC
    /// period of both buses and the period of the RPDOs.
    pub fn control_period(&self) -> std::time::Duration {
        std::time::Duration::from_micros(self.control_thread.period_us)
    }
}

/// The two CAN buses. Naming the same interface (and transport) twice puts everything on one
/// bus: the node ids and the bus budget are then checked across both.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Buses {
    /// The drive bus: the CANopen master's SYNC, RPDOs, TPDOs, SDOs, heartbeats.
    pub drives: CanBus,
    /// The sensor bus: the JR3 sensors (and the SYNC they answer in sync mode).
    pub sensors: CanBus,
}

/// How a bus is reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// A SocketCAN interface (`can0` on the robot, `vcan0` in the vcan harness).
    #[default]
    Socketcan,
    /// The in-process bus with bit timing (the simulator and host tests); `interface` is then
    /// only its name, and two buses with one name are one bus.
    Virtual,
}

/// One CAN bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanBus {
    /// `socketcan` (default) or `virtual`.
    #[serde(default)]
    pub transport: Transport,
    /// Interface name (`can0`, `vcan1`, a udev name such as `can-drives`); required.
    pub interface: String,
    /// Bitrate in bit/s; start-up refuses an interface at another bitrate. Default 1 000 000.
    #[serde(default = "defaults::bitrate")]
    pub bitrate: u32,
    /// Largest average load of the bus's periodic schedule (worst-case stuffing), as a fraction;
    /// the rest is room for SDOs, EMCYs and retransmissions. Default 0.70.
    #[serde(default = "defaults::max_load")]
    pub max_load: f64,
}

impl CanBus {
    /// A SocketCAN bus on `interface` with the default bitrate and load limit.
    pub fn new(interface: &str) -> Self {
        CanBus {
            transport: Transport::Socketcan,
            interface: interface.to_string(),
            bitrate: defaults::bitrate(),
            max_load: defaults::max_load(),
        }
    }
}

/// The velocity mode the drives run in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VelocityMode {
    /// Cyclic synchronous velocity (CiA 402 mode 9): the master's target every SYNC, no drive
    /// ramp. The default.
    #[default]
    Csv,
    /// Profile velocity (mode 3): the drive ramps to each target.
    Pv,
}

/// The CANopen network of the wheel drives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drives {
    /// The master's (this program's) node id, watched by the drives. Default 127.
    #[serde(default = "defaults::master_node")]
    pub master_node: u8,
    /// The master's heartbeat period in ms. Default 20.
    #[serde(default = "defaults::master_heartbeat_ms")]
    pub master_heartbeat_ms: u64,
    /// `csv` (default) or `pv`.
    #[serde(default)]
    pub mode: VelocityMode,
    /// Radius of the driven wheels in m (also the controller's kinematics). Default 0.1.
    #[serde(default = "defaults::wheel_radius_m")]
    pub wheel_radius_m: f64,
    /// Distance between the wheels' contact points in m (the controller's kinematics).
    /// Default 0.5.
    #[serde(default = "defaults::track_width_m")]
    pub track_width_m: f64,
    /// Largest wheel speed in rad/s: the controller scales both wheels down to it, and each
    /// drive clamps its target to it. Default 6.0 (0.6 m/s at a 0.1 m wheel).
    #[serde(default = "defaults::max_wheel_speed_rad_s")]
    pub max_wheel_speed_rad_s: f64,
    /// Time constant in s of the drives' velocity loop with the robot's heaviest load (the
    /// controller's supervision models the wheels as this first-order lag; 0 treats them as
    /// ideal, as the paper does). Default 0.026, identified from the drive emulator's step
    /// response; over-estimating is safe, under-estimating is not (`docs/simulation.md`).
    #[serde(default = "defaults::velocity_time_constant_s")]
    pub velocity_time_constant_s: f64,
    /// The most the robot may decelerate in the drives' own quick stop (the safety monitor's,
    /// their watchdog's on a lost master, their fault reaction's), m/s² at the rim. The
    /// program writes each drive's 0x6085 at `quick_stop_tracking_margin` below it: a wheel
    /// lags the drive's ramp by its velocity loop and then catches up, harder than the ramp
    /// for a moment. Unset: each drive keeps its own 0x6085 (or
    /// `drives.<side>.quick_stop_deceleration`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quick_stop_mps2: Option<f64>,
    /// How far below `quick_stop_mps2` the drives' 0x6085 ramp is set, a fraction, 0..0.5.
    /// Default 0.03 (the emulated drives' wheels overshoot their ramp by 1.6 to 1.9 %; measure
    /// the robot's own drives).
    #[serde(default = "defaults::quick_stop_tracking_margin")]
    pub quick_stop_tracking_margin: f64,
    /// The left wheel's drive.
    pub left: Drive,
    /// The right wheel's drive.
    pub right: Drive,
}

/// The unit of a drive's velocity objects (0x60FF, 0x606C).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VelocityUnit {
    /// Encoder counts per second (CiA 402 default). The default.
    #[default]
    CountsPerSecond,
    /// Motor revolutions per minute.
    MotorRpm,
    /// Any other unit: `{ per_motor_rad_per_second = K }`, K drive units per motor rad/s.
    PerMotorRadPerSecond(f64),
}

/// One wheel drive (CiA 402).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drive {
    /// CANopen node id, 1..=127; required.
    pub node: u8,
    /// `1`, or `-1` for the mirrored side, so that a positive wheel speed drives the robot
    /// forward; required.
    pub sign: i8,
    /// Motor turns per wheel turn. Default 30.
    #[serde(default = "defaults::gear_ratio")]
    pub gear_ratio: f64,
    /// Encoder counts per motor turn, after quadrature. Default 2000 (500 lines).
    #[serde(default = "defaults::counts_per_motor_rev")]
    pub counts_per_motor_rev: f64,
    /// `counts_per_second` (default), `motor_rpm` or `{ per_motor_rad_per_second = K }`.
    #[serde(default)]
    pub velocity_unit: VelocityUnit,
    /// Rated motor torque in N m, the reference of 0x6077; unset by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motor_rated_torque_nm: Option<f64>,
    /// The drive-side watchdog: the drive watches the master's heartbeat with this timeout
    /// (0x1016) and quick-stops when it is lost (0x6007, 0x605A). Default 100 ms.
    #[serde(default = "defaults::watchdog_timeout_ms")]
    pub watchdog_timeout_ms: u64,
    /// Skip the drive-side watchdog: a drive in velocity mode then keeps running when this
    /// program dies. Only for a drive that cannot do it, knowingly. Default false.
    #[serde(default)]
    pub watchdog_waived: bool,
    /// The drive's heartbeat period (0x1017) in ms. Default 20.
    #[serde(default = "defaults::drive_heartbeat_period_ms")]
    pub heartbeat_period_ms: u64,
    /// The master declares the drive lost after this long without its heartbeat, in ms: the
    /// detection bound of a lost drive. Default 100.
    #[serde(default = "defaults::drive_heartbeat_timeout_ms")]
    pub heartbeat_timeout_ms: u64,
    /// Wait for the boot-up message after the NMT reset, ms. Default 5000.
    #[serde(default = "defaults::boot_timeout_ms")]
    pub boot_timeout_ms: u64,
    /// Longest time the CiA 402 state machine may take to enable, ms. Default 1000.
    #[serde(default = "defaults::enable_timeout_ms")]
    pub enable_timeout_ms: u64,
    /// The master zeroes the target when no command came for this long, ms. Default 100.
    #[serde(default = "defaults::command_timeout_ms")]
    pub command_timeout_ms: u64,
    /// The drive's feedback (TPDO1) is stale after this long, ms: the detection bound of a
    /// silent drive. Default 20.
    #[serde(default = "defaults::feedback_timeout_ms")]
    pub feedback_timeout_ms: u64,
    /// An SDO answer (configuration at boot, start-up's first read of 0x1000) is waited for
    /// this long before a retry (two retries), ms. Default 100.
    #[serde(default = "defaults::sdo_timeout_ms")]
    pub sdo_timeout_ms: u64,
    /// 0x605A quick stop option code. Default 6: ramp, then stay in quick stop active holding
    /// zero speed (a rollator on a slope must not roll away).
    #[serde(default = "defaults::quick_stop_option")]
    pub quick_stop_option: i16,
    /// 0x6007 abort connection option code written with the watchdog. Default 3 (quick stop);
    /// vendors differ, check the drive's manual.
    #[serde(default = "defaults::abort_connection_option")]
    pub abort_connection_option: i16,
    /// 0x6085 quick stop deceleration in drive units/s; unset by default (the drive's own).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quick_stop_deceleration: Option<u32>,
}

impl Drive {
    /// A drive at `node` with `sign` and every default.
    pub fn new(node: u8, sign: i8) -> Self {
        Drive {
            node,
            sign,
            gear_ratio: defaults::gear_ratio(),
            counts_per_motor_rev: defaults::counts_per_motor_rev(),
            velocity_unit: VelocityUnit::default(),
            motor_rated_torque_nm: None,
            watchdog_timeout_ms: defaults::watchdog_timeout_ms(),
            watchdog_waived: false,
            heartbeat_period_ms: defaults::drive_heartbeat_period_ms(),
            heartbeat_timeout_ms: defaults::drive_heartbeat_timeout_ms(),
            boot_timeout_ms: defaults::boot_timeout_ms(),
            enable_timeout_ms: defaults::enable_timeout_ms(),
            command_timeout_ms: defaults::command_timeout_ms(),
            feedback_timeout_ms: defaults::feedback_timeout_ms(),
            sdo_timeout_ms: defaults::sdo_timeout_ms(),
            quick_stop_option: defaults::quick_stop_option(),
            abort_connection_option: defaults::abort_connection_option(),
            quick_stop_deceleration: None,
        }
    }
}

/// How the JR3 sensors stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Jr3Mode {
    /// One sample per SYNC on the sensor bus, which the control thread sends every period: the
    /// samples are on the control thread's clock. The default.
    #[default]
    Sync,
    /// One sample every `jr3.async_period_us`, on the sensor's own clock.
    Async,
}

/// The two handle sensors and their common settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Jr3Sensors {
    /// `sync` (default) or `async`.
    #[serde(default)]
    pub mode: Jr3Mode,
    /// Period of async streaming in us (only with `mode = "async"`). Default 1000.
    #[serde(default = "defaults::jr3_async_period_us")]
    pub async_period_us: u64,
    /// The firmware's first-order low-pass cutoff in Hz, 0 = none (0.01 Hz steps, at most
    /// 655.35). Default 50 (about 3 ms of lag).
    #[serde(default = "defaults::jr3_cutoff_hz")]
    pub cutoff_hz: f64,
    /// Wait for each ACK, ms. Default 250 (the Jr3Mbed host's).
    #[serde(default = "defaults::jr3_ack_timeout_ms")]
    pub ack_timeout_ms: u64,
    /// Time between start and zeroing the offsets (hands off), ms. Default 100.
    #[serde(default = "defaults::jr3_settle_before_zero_ms")]
    pub settle_before_zero_ms: u64,
    /// A raw count beyond this is near saturation. Default 26214 (80 % of full scale).
    #[serde(default = "defaults::jr3_near_saturation_counts")]
    pub near_saturation_counts: u16,
    /// Dead-band of the driving force in N. Default 2.
    #[serde(default = "defaults::jr3_deadband_force_n")]
    pub deadband_force_n: f64,
    /// Dead-band of the yaw moment in N m. Default 0.5.
    #[serde(default = "defaults::jr3_deadband_moment_nm")]
    pub deadband_moment_nm: f64,
    /// The sensor under the left handle.
    pub left: Jr3Sensor,
    /// The sensor under the right handle.
    pub right: Jr3Sensor,
}

/// One handle sensor: its node id and how it is mounted (the side is its table's name).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Jr3Sensor {
    /// Node id, 1..=127, unique on its bus among the CANopen nodes and the other sensor (the
    /// JR3 ids are operation + node, like CANopen's function code + node); required.
    pub node: u8,
    /// The sensor origin in the robot frame (x forward, y left, z up, origin at the wheel axle
    /// midpoint), m; required.
    pub position_m: [f64; 3],
    /// Sensor axes to robot axes as roll, pitch, yaw in rad (`R = Rz(yaw) Ry(pitch) Rx(roll)`);
    /// required.
    pub rotation_rpy_rad: [f64; 3],
}

/// The laser models the driver knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LaserModel {
    /// Hokuyo URG-04LX: 10 scans/s, steps 44..=725.
    Urg,
    /// Hokuyo UTM-30LX: 40 scans/s, steps 0..=1080.
    Utm,
}

impl LaserModel {
    /// The model's name as the sensor gives it (`URG-04LX`, `UTM-30LX`).
    pub const fn name(self) -> &'static str {
        match self {
            LaserModel::Urg => "URG-04LX",
            LaserModel::Utm => "UTM-30LX",
        }
    }

    /// First and last measurable step (AMIN, AMAX).
    pub fn step_range(self) -> (u16, u16) {
        match self {
            LaserModel::Urg => (44, 725),
            LaserModel::Utm => (0, 1080),
        }
    }

    /// Time of one scan (600 and 2400 rpm).
    pub fn scan_period(self) -> std::time::Duration {
        match self {
            LaserModel::Urg => std::time::Duration::from_millis(100),
            LaserModel::Utm => std::time::Duration::from_millis(25),
        }
    }
}

/// Pose of the laser in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaserMount {
    /// Position along x (forward), m.
    pub x_m: f64,
    /// Position along y (left), m.
    pub y_m: f64,
    /// Direction of the laser's 0 angle, rad counter-clockwise from x (pi = backwards).
    pub yaw_rad: f64,
}

/// The rear laser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Laser {
    /// Device path: a udev name (`/dev/rollator/laser-feet`), a tty or an emulator's pty link;
    /// required.
    pub device: PathBuf,
    /// `urg` or `utm`; start-up refuses a sensor that identifies as another model; required.
    pub model: LaserModel,
    /// Where the laser sits; required.
    pub mount: LaserMount,
    /// `[first, last]` step measured; unset: the model's whole range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<[u16; 2]>,
    /// Steps grouped into one reading, 1..=99. Default 1.
    #[serde(default = "defaults::laser_cluster")]
    pub cluster: u8,
    /// Longest wait for one reply, ms. Default 500.
    #[serde(default = "defaults::laser_reply_timeout_ms")]
    pub reply_timeout_ms: u64,
    /// Longest gap between scans before the driver resets the stream, ms; unset: three scan
    /// periods plus `reply_timeout_ms`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stall_timeout_ms: Option<u64>,
}

/// The hard-deadline control thread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlThread {
    /// Control period in us: the controller's period, and the SYNC and RPDO period of both
    /// buses (the control thread sends them right after each step). Default 1000 (1 kHz).
    pub period_us: u64,
    /// `SCHED_FIFO` priority, 1..=99. Default 80 (above the kernel's IRQ threads at 50).
    pub priority: i32,
    /// Pin the thread to this CPU (best an isolated one); unset: any CPU.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu: Option<usize>,
    /// `mlockall` so that no page fault reaches the cycle. Default true.
    pub lock_memory: bool,
    /// Run at normal priority when the system refuses real-time setup (simulator, tests): this
    /// thread's, and `async_runtime.priority`'s; the robot must not. Default false.
    pub allow_non_realtime: bool,
}

impl Default for ControlThread {
    fn default() -> Self {
        ControlThread {
            period_us: 1000,
            priority: 80,
            cpu: None,
            lock_memory: true,
            allow_non_realtime: false,
        }
    }
}

/// The runtime of the program's asynchronous side: the CANopen master with its heartbeat and
/// feedback handling, the JR3 and SCIP drivers, the bridges to the control thread, the safety
/// monitor, the flight recorder and the status socket.
///
/// Its feedback paths have detection bounds of 20 ms (`drives.*.feedback_timeout_ms`,
/// `safety.jr3_stale_ms`): at `SCHED_OTHER` any busy process beside it can hold it off its CPU
/// that long and stop the robot (the simulator's CPU hog row, `docs/faults.md`), so on the
/// robot its threads run at `SCHED_FIFO`, below the control thread and the kernel's threaded
/// interrupt handlers (50) that bring it its frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AsyncRuntime {
    /// `SCHED_FIFO` priority of its threads, 1..=99 and below `control_thread.priority`; 0:
    /// `SCHED_OTHER`. Default 40. Refused by the system: a start-up error, unless
    /// `control_thread.allow_non_realtime` (then it runs at `SCHED_OTHER`, with a warning).
    pub priority: i32,
    /// Worker threads, 1..=64. Default 2.
    pub worker_threads: usize,
}

impl Default for AsyncRuntime {
    fn default() -> Self {
        AsyncRuntime {
            priority: 40,
            worker_threads: 2,
        }
    }
}

/// What the drives do once a stop has come to rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AfterStop {
    /// Quick stop and stay there: the power stage holds the wheels at zero speed (a rollator on
    /// a slope does not roll away). The default.
    #[default]
    Hold,
    /// Quick stop, then switch the power stage off: the wheels roll freely (the robot can be
    /// pushed by hand when not armed).
    Disable,
}

/// The safety monitor's limits. Each fault's detection bound is named after the fault;
/// drive heartbeat and feedback bounds are per drive (`drives.<side>.heartbeat_timeout_ms`,
/// `feedback_timeout_ms`); bus-off, error-passive, drive faults, EMCYs, saturated JR3 samples
/// and controller conflicts are acted on when they are reported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyLimits {
    /// Both handles held for this long (with everything else ready) arms the robot, ms.
    /// Default 1000.
    pub arm_hold_ms: u64,
    /// A handle is held when its vertical force exceeds this, N. Default 15.
    pub hands_on_n: f64,
    /// A held handle is let go when its vertical force falls below this, N (below
    /// `hands_on_n`: the hysteresis). Default 8.
    pub hands_off_n: f64,
    /// A handle let go for this long while armed starts a controlled stop, ms. Default 200.
    pub hands_off_after_ms: u64,
    /// A controlled stop that has not reached standstill after this long is finished by the
    /// drives' quick stop, ms; at least the ramp from `controller.limits.max_speed` at
    /// `controller.limits.stop_deceleration` (the deceleration of every controlled stop).
    /// Default 1500.
    pub stop_timeout_ms: u64,
    /// Both measured wheel speeds below this is standstill, rad/s. Default 0.05.
    pub standstill_rad_s: f64,
    /// `hold` (default) or `disable`: the drives after a stop has come to rest.
    pub after_stop: AfterStop,
    /// A JR3 sample older than this is a fault (detection bound), ms; also the control
    /// thread's handle-input age limit. Default 20.
    pub jr3_stale_ms: u64,
    /// More than this many lost or mismatched JR3 sample pairs within
    /// `jr3_counter_gap_window_ms` is a fault. Default 5 (1..=64).
    pub jr3_max_counter_gaps: u32,
    /// The window of `jr3_max_counter_gaps`, ms. Default 1000.
    pub jr3_counter_gap_window_ms: u64,
    /// No laser scan for this long is a fault, ms (at least two scan periods of the model).
    /// Default 300.
    pub laser_stale_ms: u64,
    /// A feet estimate older than this while armed is a fault, ms (lost track is a fault as
    /// soon as the tracker reports it). Default 300.
    pub feet_stale_ms: u64,
    /// No cycle report from the control thread for this long is a fault (a stalled thread),
    /// ms. Default 20.
    pub control_stale_ms: u64,
    /// This many consecutive missed deadlines are a fault (and latch the control thread's own
    /// stop). Default 3.
    pub max_consecutive_overruns: u32,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        SafetyLimits {
            arm_hold_ms: 1000,
            hands_on_n: 15.0,
            hands_off_n: 8.0,
            hands_off_after_ms: 200,
            stop_timeout_ms: 1500,
            standstill_rad_s: 0.05,
            after_stop: AfterStop::Hold,
            jr3_stale_ms: 20,
            jr3_max_counter_gaps: 5,
            jr3_counter_gap_window_ms: 1000,
            laser_stale_ms: 300,
            feet_stale_ms: 300,
            control_stale_ms: 20,
            max_consecutive_overruns: 3,
        }
    }
}

/// Log output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    /// Human-readable lines (a terminal). The default.
    #[default]
    Text,
    /// One JSON object per line.
    Json,
    /// The systemd journal, with structured fields (running as a service).
    Journald,
}

/// Logging and the periodic health summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Diagnostics {
    /// One health summary line every this many ms. Default 5000.
    pub summary_interval_ms: u64,
    /// `text` (default), `json` or `journald`; `--log-format` overrides it.
    pub log_format: LogFormat,
    /// Default log filter in `RUST_LOG` syntax; `RUST_LOG` overrides it. Default `info`.
    pub filter: String,
}

impl Default for Diagnostics {
    fn default() -> Self {
        Diagnostics {
            summary_interval_ms: 5000,
            log_format: LogFormat::Text,
            filter: "info".to_string(),
        }
    }
}

/// The local status socket (`rollator status`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StatusSocket {
    /// Serve the status socket. Default true.
    pub enabled: bool,
    /// Path of the Unix socket (at most 107 bytes). Default `/run/rollator/status.sock`.
    pub path: PathBuf,
    /// Group that may read the status (the socket is mode 0660 and chowned to it); unset: the
    /// program's own group.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub group: Option<String>,
    /// Group whose members may also ask to clear a latched fault over the socket
    /// (`rollator status --clear-fault`; the safety monitor's rules still apply and clearing
    /// never arms); unset: only root and the program's own user may.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub control_group: Option<String>,
}

impl Default for StatusSocket {
    fn default() -> Self {
        StatusSocket {
            enabled: true,
            path: PathBuf::from("/run/rollator/status.sock"),
            group: None,
            control_group: None,
        }
    }
}

/// The flight recorder (`[recorder]`): what it keeps, and where and when it writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlightRecorderConfig {
    /// Record at all. Default true.
    pub enabled: bool,
    /// Keep the last this many seconds (1..=600). Default 10. Memory: the CAN rings are sized
    /// for a saturated bus at its bitrate (about 21,000 frames/s at 1 Mbit/s, 32 bytes each),
    /// the cycles for the control rate, the laser for 256 KiB/s: about 16 MB for 10 s.
    pub seconds: u64,
    /// Where recordings go, one time-stamped directory each. Default
    /// `/var/lib/rollator/recordings` (the service's `StateDirectory`); when it cannot be
    /// created or written, `$TMPDIR/rollator-recordings`, logged as a warning.
    pub directory: PathBuf,
    /// Recordings kept in `directory`, the oldest removed first (0: all). Default 50.
    pub keep: u32,
    /// A copy of the controller's state every this many ms, for a replay of the window from
    /// its start (`rollator replay`). Default 500; at least one control period.
    pub snapshot_interval_ms: u64,
    /// After a stop has finished, keep recording this long before writing, ms (the drives'
    /// standstill and quick stop are in the recording). Default 1000, at most 10000.
    pub post_trigger_ms: u64,
    /// Also write after every stop the user makes (letting go of the handles), not only after
    /// faults and at shutdown. Default true.
    pub on_every_stop: bool,
}

impl Default for FlightRecorderConfig {
    fn default() -> Self {
        FlightRecorderConfig {
            enabled: true,
            seconds: 10,
            directory: PathBuf::from("/var/lib/rollator/recordings"),
            keep: 50,
            snapshot_interval_ms: 500,
            post_trigger_ms: 1000,
            on_every_stop: true,
        }
    }
}

/// The default of each key that has one (serde's per-field defaults).
pub(crate) mod defaults {
    pub fn bitrate() -> u32 {
        1_000_000
    }
    pub fn max_load() -> f64 {
        0.70
    }
    pub fn master_node() -> u8 {
        127
    }
    pub fn master_heartbeat_ms() -> u64 {
        20
    }
    pub fn wheel_radius_m() -> f64 {
        0.1
    }
    pub fn track_width_m() -> f64 {
        0.5
    }
    pub fn max_wheel_speed_rad_s() -> f64 {
        6.0
    }
    pub fn velocity_time_constant_s() -> f64 {
        rollator_control::DriveGeometry::default().velocity_time_constant
    }
    pub fn gear_ratio() -> f64 {
        30.0
    }
    pub fn counts_per_motor_rev() -> f64 {
        2000.0
    }
    pub fn watchdog_timeout_ms() -> u64 {
        100
    }
    pub fn drive_heartbeat_period_ms() -> u64 {
        20
    }
    pub fn drive_heartbeat_timeout_ms() -> u64 {
        100
    }
    pub fn boot_timeout_ms() -> u64 {
        5000
    }
    pub fn enable_timeout_ms() -> u64 {
        1000
    }
    pub fn command_timeout_ms() -> u64 {
        100
    }
    pub fn feedback_timeout_ms() -> u64 {
        20
    }
    pub fn sdo_timeout_ms() -> u64 {
        100
    }
    pub fn quick_stop_tracking_margin() -> f64 {
        0.03
    }
    pub fn quick_stop_option() -> i16 {
        6
    }
    pub fn abort_connection_option() -> i16 {
        3
    }
    pub fn jr3_async_period_us() -> u64 {
        1000
    }
    pub fn jr3_cutoff_hz() -> f64 {
        50.0
    }
    pub fn jr3_ack_timeout_ms() -> u64 {
        250
    }
    pub fn jr3_settle_before_zero_ms() -> u64 {
        100
    }
    pub fn jr3_near_saturation_counts() -> u16 {
        26214
    }
    pub fn jr3_deadband_force_n() -> f64 {
        2.0
    }
    pub fn jr3_deadband_moment_nm() -> f64 {
        0.5
    }
    pub fn laser_cluster() -> u8 {
        1
    }
    pub fn laser_reply_timeout_ms() -> u64 {
        500
    }
}
