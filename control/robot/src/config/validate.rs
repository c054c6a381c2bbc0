//! Parsing with key paths, and every check of a configuration.

use std::time::Duration;

use super::error::{ConfigError, KeyError};
use super::{
    AfterStop, CanBus, Drive, FEET_REGION_MARGIN_M, Jr3Mode, Jr3Sensor, RobotConfig, Transport,
    VelocityUnit,
};

/// What a configuration that passed its checks puts on its buses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConfigSummary {
    /// Average load of the drive bus's periodic schedule (fraction, worst-case stuffing).
    pub drive_bus_load: f64,
    /// Average load of the sensor bus's periodic schedule; equal to `drive_bus_load` when the
    /// two buses are one.
    pub sensor_bus_load: f64,
    /// Both buses name one interface: everything shares it.
    pub shared_bus: bool,
    /// The control period (also the SYNC period).
    pub control_period: Duration,
}

/// Keys other sections own, refused where the foreign config types would accept them.
const MOVED_KEYS: &[(&str, &str, &str)] = &[
    (
        "controller",
        "control_period",
        "control_thread.period_us sets the period of the controller, the control thread and SYNC",
    ),
    (
        "controller",
        "drive",
        "drives.wheel_radius_m, drives.track_width_m, drives.max_wheel_speed_rad_s and drives.velocity_time_constant_s set the wheel geometry",
    ),
    ("feet", "laser", "laser.mount sets the laser's pose"),
];

/// TOML text to a configuration, every refusal naming its key (not yet checked).
pub(crate) fn parse(text: &str, origin: &str) -> Result<RobotConfig, ConfigError> {
    let line_of = |span: Option<std::ops::Range<usize>>| {
        span.map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
    };
    let syntax = |e: toml::de::Error| {
        let offset = e.span().map(|s| s.start).unwrap_or(0).min(text.len());
        let before = &text[..offset];
        let line = before.matches('\n').count() + 1;
        let column = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
        ConfigError::Syntax {
            origin: origin.to_string(),
            line,
            column,
            message: e.message().trim().to_string(),
            source: Box::new(e),
        }
    };
    let table: toml::Table = toml::from_str(text).map_err(syntax)?;
    for (section, key, instead) in MOVED_KEYS {
        if table
            .get(*section)
            .and_then(|s| s.as_table())
            .is_some_and(|s| s.contains_key(*key))
        {
            return Err(KeyError::new(
                format!("{section}.{key}"),
                format!("not set here: {instead}"),
            )
            .into_config_error(origin, None));
        }
    }
    let deserializer = toml::de::Deserializer::parse(text).map_err(syntax)?;
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let path = toml_path(e.path());
        let inner = e.into_inner();
        let line = line_of(inner.span());
        let message = inner.message().trim().to_string();
        let join = |field: &str| {
            if path.is_empty() {
                field.to_string()
            } else {
                format!("{path}.{field}")
            }
        };
        let (key, reason) = if let Some(field) = quoted_after(&message, "missing field ") {
            (
                join(field),
                "required: this key has no default (it binds the program to this robot's hardware)"
                    .to_string(),
            )
        } else if message.starts_with("unknown field ") {
            let expected = message
                .split_once(", expected ")
                .map(|(_, e)| format!(" (expected {e})"))
                .unwrap_or_default();
            (path.clone(), format!("unknown key{expected}"))
        } else {
            (path.clone(), message.clone())
        };
        KeyError::new(key, reason)
            .with_source(inner)
            .into_config_error(origin, line)
    })
}

/// `path` as the dotted key a person writes in the file: `serde_path_to_error`'s form, but a
/// key that is not a bare TOML key (empty, or with dots, spaces, quotes) quoted as TOML quotes
/// it, so that the refusal of `"" = 3` names `""` rather than nothing. The root: empty.
fn toml_path(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let bare = |key: &str| {
        !key.is_empty()
            && key
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    };
    let mut out = String::new();
    for segment in path {
        let text = match segment {
            Segment::Seq { index } => {
                out.push_str(&format!("[{index}]"));
                continue;
            }
            Segment::Map { key } | Segment::Enum { variant: key } if !bare(key) => {
                format!("{key:?}")
            }
            other => other.to_string(),
        };
        if !out.is_empty() {
            out.push('.');
        }
        out.push_str(&text);
    }
    out
}

/// The field name in "missing field `name`".
fn quoted_after<'a>(message: &'a str, prefix: &str) -> Option<&'a str> {
    let rest = message.strip_prefix(prefix)?;
    let rest = rest.strip_prefix('`')?;
    rest.split_once('`').map(|(name, _)| name)
}

fn ms(value: u64) -> Duration {
    Duration::from_millis(value)
}

fn positive(key: &str, value: f64) -> Result<(), KeyError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("{value} must be a positive number"),
        ))
    }
}

fn non_negative(key: &str, value: f64) -> Result<(), KeyError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("{value} must be a number of at least 0"),
        ))
    }
}

fn finite(key: &str, values: &[f64]) -> Result<(), KeyError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(KeyError::new(
            format!("{key}[{i}]"),
            format!("{} is not a finite number", values[i]),
        )),
    }
}

fn at_least_ms(key: &str, value: u64, minimum: Duration, why: &str) -> Result<(), KeyError> {
    if ms(value) >= minimum && value > 0 {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("{value} ms is too short: must be at least {minimum:?} ({why})"),
        ))
    }
}

fn u16_ms(key: &str, value: u64) -> Result<(), KeyError> {
    if (1..=u16::MAX as u64).contains(&value) {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("{value} ms does not fit the 16-bit CANopen field (1..=65535)"),
        ))
    }
}

/// The rules of `dev_valid_name` in the Linux kernel: 1..=15 bytes, no `/`, `:` or white
/// space, not `.` or `..`.
fn interface_name(key: &str, name: &str) -> Result<(), KeyError> {
    let bad = |why: &str| Err(KeyError::new(key, format!("{name:?} {why}")));
    if name.is_empty() {
        return bad("is empty: name the interface (can0, vcan0, can-drives)");
    }
    if name.len() > 15 {
        return bad("is longer than the 15 bytes a Linux interface name may have");
    }
    if name == "."
        || name == ".."
        || name
            .chars()
            .any(|c| c == '/' || c == ':' || c.is_whitespace())
    {
        return bad("is not a Linux interface name (no '/', ':' or spaces)");
    }
    Ok(())
}

fn canopen_node(key: &str, node: u8) -> Result<(), KeyError> {
    if (1..=127).contains(&node) {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("{node} is not a CANopen node id (1..=127)"),
        ))
    }
}

fn jr3_node(key: &str, node: u8) -> Result<(), KeyError> {
    if (1..=127).contains(&node) {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("{node} is not a JR3 node id (1..=127)"),
        ))
    }
}

impl CanBus {
    fn check(&self, key: &str) -> Result<(), KeyError> {
        match self.transport {
            Transport::Socketcan => interface_name(&format!("{key}.interface"), &self.interface)?,
            Transport::Virtual => {
                if self.interface.is_empty() {
                    return Err(KeyError::new(
                        format!("{key}.interface"),
                        "is empty: name the in-process bus",
                    ));
                }
            }
        }
        if !(10_000..=1_000_000).contains(&self.bitrate) {
            return Err(KeyError::new(
                format!("{key}.bitrate"),
                format!(
                    "{} bit/s is not a classic CAN bitrate (10000..=1000000)",
                    self.bitrate
                ),
            ));
        }
        if !(self.max_load.is_finite() && self.max_load > 0.0 && self.max_load <= 1.0) {
            return Err(KeyError::new(
                format!("{key}.max_load"),
                format!("{} must be a fraction in (0, 1]", self.max_load),
            ));
        }
        Ok(())
    }

    /// Whether two buses are the same wire.
    pub(crate) fn same_bus(&self, other: &CanBus) -> bool {
        self.transport == other.transport && self.interface == other.interface
    }
}

impl Drive {
    fn check(&self, key: &str, config: &RobotConfig) -> Result<(), KeyError> {
        let k = |field: &str| format!("{key}.{field}");
        let period = config.control_period();
        canopen_node(&k("node"), self.node)?;
        if self.sign != 1 && self.sign != -1 {
            return Err(KeyError::new(
                k("sign"),
                format!(
                    "{} must be 1, or -1 for the mirrored side (a positive wheel speed drives the robot forward)",
                    self.sign
                ),
            ));
        }
        positive(&k("gear_ratio"), self.gear_ratio)?;
        positive(&k("counts_per_motor_rev"), self.counts_per_motor_rev)?;
        if let VelocityUnit::PerMotorRadPerSecond(factor) = self.velocity_unit {
            positive(&k("velocity_unit.per_motor_rad_per_second"), factor)?;
        }
        if let Some(torque) = self.motor_rated_torque_nm {
            positive(&k("motor_rated_torque_nm"), torque)?;
        }
        u16_ms(&k("heartbeat_period_ms"), self.heartbeat_period_ms)?;
        if self.heartbeat_timeout_ms <= self.heartbeat_period_ms {
            return Err(KeyError::new(
                k("heartbeat_timeout_ms"),
                format!(
                    "{} ms must exceed the drive's heartbeat period {} ms ({key}.heartbeat_period_ms)",
                    self.heartbeat_timeout_ms, self.heartbeat_period_ms
                ),
            ));
        }
        if !self.watchdog_waived {
            u16_ms(&k("watchdog_timeout_ms"), self.watchdog_timeout_ms)?;
            if self.watchdog_timeout_ms <= config.drives.master_heartbeat_ms {
                return Err(KeyError::new(
                    k("watchdog_timeout_ms"),
                    format!(
                        "{} ms must exceed the master's heartbeat period {} ms (drives.master_heartbeat_ms), or the drive stops on a healthy master",
                        self.watchdog_timeout_ms, config.drives.master_heartbeat_ms
                    ),
                ));
            }
            if !(1..=3).contains(&self.abort_connection_option) {
                return Err(KeyError::new(
                    k("abort_connection_option"),
                    format!(
                        "{} does not stop the drive when the master is lost: use 1 (fault), 2 (disable voltage) or 3 (quick stop), or waive the watchdog knowingly ({key}.watchdog_waived)",
                        self.abort_connection_option
                    ),
                ));
            }
        }
        at_least_ms(
            &k("boot_timeout_ms"),
            self.boot_timeout_ms,
            ms(1),
            "a positive time",
        )?;
        at_least_ms(
            &k("enable_timeout_ms"),
            self.enable_timeout_ms,
            ms(1),
            "a positive time",
        )?;
        at_least_ms(
            &k("command_timeout_ms"),
            self.command_timeout_ms,
            period * 2,
            "two control periods: a command comes every period",
        )?;
        at_least_ms(
            &k("feedback_timeout_ms"),
            self.feedback_timeout_ms,
            period * 2,
            "two control periods: TPDO1 answers every SYNC",
        )?;
        at_least_ms(
            &k("sdo_timeout_ms"),
            self.sdo_timeout_ms,
            ms(1),
            "a positive time",
        )?;
        if self.sdo_timeout_ms > 10_000 {
            return Err(KeyError::new(
                k("sdo_timeout_ms"),
                format!(
                    "{} ms is longer than any drive needs to answer (at most 10000)",
                    self.sdo_timeout_ms
                ),
            ));
        }
        if !(0..=8).contains(&self.quick_stop_option) {
            return Err(KeyError::new(
                k("quick_stop_option"),
                format!(
                    "{} is not a CiA 402 quick stop option code (0..=8)",
                    self.quick_stop_option
                ),
            ));
        }
        if config.safety.after_stop == AfterStop::Hold && !(5..=8).contains(&self.quick_stop_option)
        {
            return Err(KeyError::new(
                k("quick_stop_option"),
                format!(
                    "{} leaves quick stop active once stopped, so the drive cannot hold the robot (safety.after_stop = \"hold\"): use 5..=8 (6 = quick ramp and stay)",
                    self.quick_stop_option
                ),
            ));
        }
        Ok(())
    }
}

impl Jr3Sensor {
    fn check(&self, key: &str) -> Result<(), KeyError> {
        jr3_node(&format!("{key}.node"), self.node)?;
        finite(&format!("{key}.position_m"), &self.position_m)?;
        finite(&format!("{key}.rotation_rpy_rad"), &self.rotation_rpy_rad)?;
        Ok(())
    }
}

/// A node on a bus, for the uniqueness check.
struct BusNode {
    key: &'static str,
    node: u8,
    jr3: bool,
}

fn unique_nodes(nodes: &[BusNode], interface: &str) -> Result<(), KeyError> {
    for (i, a) in nodes.iter().enumerate() {
        if let Some(b) = nodes[..i].iter().find(|b| b.node == a.node) {
            let why = if a.jr3 != b.jr3 {
                ": JR3 ids are operation + node like CANopen's function code + node (START_SYNC 0x180+n is TPDO1, START_ASYNC 0x200+n is RPDO1, FORCES 0x600+n is an SDO request, BOOTUP 0x700+n is the heartbeat), so each would take the other's frames for its own"
            } else {
                ": two nodes with one id answer each other's frames"
            };
            return Err(KeyError::new(
                a.key,
                format!(
                    "{} is also {} on the same bus ({interface}){why}",
                    a.node, b.key
                ),
            ));
        }
    }
    Ok(())
}

impl RobotConfig {
    /// Every check; the first failure names its key.
    pub(crate) fn check(&self) -> Result<ConfigSummary, KeyError> {
        let period = self.control_period();
        let t = &self.control_thread;
        if !(100..=100_000).contains(&t.period_us) {
            return Err(KeyError::new(
                "control_thread.period_us",
                format!(
                    "{} us is outside 100..=100000 (10 kHz to 10 Hz)",
                    t.period_us
                ),
            ));
        }
        if !(1..=99).contains(&t.priority) {
            return Err(KeyError::new(
                "control_thread.priority",
                format!("{} is not a SCHED_FIFO priority (1..=99)", t.priority),
            ));
        }
        if let Some(cpu) = t.cpu
            && cpu >= 1024
        {
            return Err(KeyError::new(
                "control_thread.cpu",
                format!("{cpu} is beyond the 1024 CPUs a CPU set can name"),
            ));
        }

        let a = &self.async_runtime;
        if !(0..=99).contains(&a.priority) {
            return Err(KeyError::new(
                "async_runtime.priority",
                format!(
                    "{} is neither a SCHED_FIFO priority (1..=99) nor 0 (SCHED_OTHER)",
                    a.priority
                ),
            ));
        }
        if a.priority >= t.priority {
            return Err(KeyError::new(
                "async_runtime.priority",
                format!(
                    "{} is not below control_thread.priority ({}): the asynchronous side would hold the control thread off its CPU",
                    a.priority, t.priority
                ),
            ));
        }
        if !(1..=64).contains(&a.worker_threads) {
            return Err(KeyError::new(
                "async_runtime.worker_threads",
                format!("{} is outside 1..=64", a.worker_threads),
            ));
        }

        self.buses.drives.check("buses.drives")?;
        self.buses.sensors.check("buses.sensors")?;
        let shared = self.buses.drives.same_bus(&self.buses.sensors);
        if shared && self.buses.drives.bitrate != self.buses.sensors.bitrate {
            return Err(KeyError::new(
                "buses.sensors.bitrate",
                format!(
                    "{} bit/s differs from buses.drives.bitrate ({} bit/s) on the same interface {}",
                    self.buses.sensors.bitrate,
                    self.buses.drives.bitrate,
                    self.buses.drives.interface
                ),
            ));
        }

        let d = &self.drives;
        canopen_node("drives.master_node", d.master_node)?;
        u16_ms("drives.master_heartbeat_ms", d.master_heartbeat_ms)?;
        positive("drives.wheel_radius_m", d.wheel_radius_m)?;
        positive("drives.track_width_m", d.track_width_m)?;
        positive("drives.max_wheel_speed_rad_s", d.max_wheel_speed_rad_s)?;
        if !(d.velocity_time_constant_s.is_finite() && d.velocity_time_constant_s >= 0.0) {
            return Err(KeyError::new(
                "drives.velocity_time_constant_s",
                format!(
                    "{} must be a finite time >= 0 s",
                    d.velocity_time_constant_s
                ),
            ));
        }
        if let Some(bound) = d.quick_stop_mps2 {
            if !(bound.is_finite() && bound > 0.0 && bound <= 20.0) {
                return Err(KeyError::new(
                    "drives.quick_stop_mps2",
                    format!("{bound} must be a deceleration in (0, 20] m/s^2"),
                ));
            }
            for (side, drive) in [("left", &d.left), ("right", &d.right)] {
                if drive.quick_stop_deceleration.is_some() {
                    return Err(KeyError::new(
                        format!("drives.{side}.quick_stop_deceleration"),
                        "set together with drives.quick_stop_mps2, which sets 0x6085 itself: keep one of them",
                    ));
                }
            }
        }
        if !(0.0..0.5).contains(&d.quick_stop_tracking_margin) {
            return Err(KeyError::new(
                "drives.quick_stop_tracking_margin",
                format!(
                    "{} must be a fraction in 0..0.5",
                    d.quick_stop_tracking_margin
                ),
            ));
        }
        d.left.check("drives.left", self)?;
        d.right.check("drives.right", self)?;

        let j = &self.jr3;
        j.left.check("jr3.left")?;
        j.right.check("jr3.right")?;
        if rollator_jr3::Cutoff::from_hz(j.cutoff_hz).is_none() {
            return Err(KeyError::new(
                "jr3.cutoff_hz",
                format!(
                    "{} Hz is not a firmware cutoff (0 = none, up to 655.35 Hz in 0.01 Hz steps)",
                    j.cutoff_hz
                ),
            ));
        }
        if j.mode == Jr3Mode::Async && !(1..=u32::MAX as u64).contains(&j.async_period_us) {
            return Err(KeyError::new(
                "jr3.async_period_us",
                format!(
                    "{} us does not fit the firmware's 32-bit period (1..=4294967295)",
                    j.async_period_us
                ),
            ));
        }
        at_least_ms(
            "jr3.ack_timeout_ms",
            j.ack_timeout_ms,
            ms(1),
            "a positive time",
        )?;
        if !(1..=i16::MAX as u16).contains(&j.near_saturation_counts) {
            return Err(KeyError::new(
                "jr3.near_saturation_counts",
                format!(
                    "{} is outside the sensor's raw range (1..=32767)",
                    j.near_saturation_counts
                ),
            ));
        }
        non_negative("jr3.deadband_force_n", j.deadband_force_n)?;
        non_negative("jr3.deadband_moment_nm", j.deadband_moment_nm)?;

        // Node ids per bus: the master and the drives on the drive bus, the sensors on the
        // sensor bus, all of them when the two are one.
        let canopen = [
            BusNode {
                key: "drives.master_node",
                node: d.master_node,
                jr3: false,
            },
            BusNode {
                key: "drives.left.node",
                node: d.left.node,
                jr3: false,
            },
            BusNode {
                key: "drives.right.node",
                node: d.right.node,
                jr3: false,
            },
        ];
        let sensors = [
            BusNode {
                key: "jr3.left.node",
                node: j.left.node,
                jr3: true,
            },
            BusNode {
                key: "jr3.right.node",
                node: j.right.node,
                jr3: true,
            },
        ];
        unique_nodes(&canopen, &self.buses.drives.interface)?;
        if shared {
            let all: Vec<BusNode> = canopen.into_iter().chain(sensors).collect();
            unique_nodes(&all, &self.buses.drives.interface)?;
        } else {
            unique_nodes(&sensors, &self.buses.sensors.interface)?;
        }

        let l = &self.laser;
        if l.device.as_os_str().is_empty() {
            return Err(KeyError::new(
                "laser.device",
                "is empty: name the laser's device (/dev/rollator/laser-feet, a tty, a pty link)",
            ));
        }
        for (field, value) in [
            ("x_m", l.mount.x_m),
            ("y_m", l.mount.y_m),
            ("yaw_rad", l.mount.yaw_rad),
        ] {
            if !value.is_finite() {
                return Err(KeyError::new(
                    format!("laser.mount.{field}"),
                    format!("{value} is not a finite number"),
                ));
            }
        }
        if let Some([first, last]) = l.steps {
            let (min, max) = l.model.step_range();
            if first > last || first < min || last > max {
                return Err(KeyError::new(
                    "laser.steps",
                    format!(
                        "[{first}, {last}] is not a step range of the {} (first <= last within {min}..={max})",
                        l.model.name()
                    ),
                ));
            }
        }
        if !(1..=99).contains(&l.cluster) {
            return Err(KeyError::new(
                "laser.cluster",
                format!("{} is outside the 2-digit SCIP field (1..=99)", l.cluster),
            ));
        }
        at_least_ms(
            "laser.reply_timeout_ms",
            l.reply_timeout_ms,
            ms(1),
            "a positive time",
        )?;
        if let Some(stall) = l.stall_timeout_ms {
            at_least_ms(
                "laser.stall_timeout_ms",
                stall,
                l.model.scan_period() * 2,
                "two scan periods of the model",
            )?;
        }

        self.feet.validate().map_err(|e| {
            let key = match &e {
                rollator_feet_tracking::FeetTrackingError::Config { key, .. }
                    if key.starts_with("laser.") =>
                {
                    format!("laser.mount.{}", &key["laser.".len()..])
                }
                rollator_feet_tracking::FeetTrackingError::Config { key, .. } => {
                    format!("feet.{key}")
                }
                _ => "feet".to_string(),
            };
            let reason = match &e {
                rollator_feet_tracking::FeetTrackingError::Config { reason, .. } => reason.clone(),
                other => other.to_string(),
            };
            KeyError::new(key, reason).with_source(e)
        })?;

        self.controller.validate().map_err(|e| {
            let key = match e.parameter {
                "control_period" => "control_thread.period_us".to_string(),
                "drive.wheel_radius" => "drives.wheel_radius_m".to_string(),
                "drive.track_width" => "drives.track_width_m".to_string(),
                "drive.max_wheel_speed" => "drives.max_wheel_speed_rad_s".to_string(),
                "drive.velocity_time_constant" => "drives.velocity_time_constant_s".to_string(),
                other => format!("controller.{other}"),
            };
            KeyError::new(key, format!("{}: {}", e.value, e.reason)).with_source(e)
        })?;

        // The supervisor holds a user who comes too near on `d_min`, and an overshoot takes them
        // a little inside it: their legs must stay in the tracker's region there, or they read
        // as feet lost and the robot stops where it should move away.
        let d_min = self.controller.distance.d_min;
        let x_max = self.feet.region_of_interest.x_max_m;
        if x_max < FEET_REGION_MARGIN_M - d_min {
            return Err(KeyError::new(
                "feet.region_of_interest.x_max_m",
                format!(
                    "{x_max} m ends the legs' search {:.3} m behind the robot, but a user held at the band's near edge (controller.distance.d_min = {d_min} m) has the centres of their legs there: set it to at least {:.3} m ({FEET_REGION_MARGIN_M} m inside d_min), or the legs of a user too near are lost and the robot stops instead of moving away",
                    -x_max,
                    FEET_REGION_MARGIN_M - d_min
                ),
            ));
        }

        let scan = self.laser.model.scan_period();
        let feet_timeout = self.controller.estimator.feet_timeout;
        if self.controller.policy != rollator_control::Policy::Nominal
            && feet_timeout < 1.5 * scan.as_secs_f64()
        {
            return Err(KeyError::new(
                "controller.estimator.feet_timeout",
                format!(
                    "{feet_timeout} s is shorter than 1.5 scan periods of the {} ({scan:?} each): the feet estimate would be stale before each new scan and the controller would keep stopping",
                    self.laser.model.name()
                ),
            ));
        }

        self.check_safety(period)?;

        let s = &self.diagnostics;
        at_least_ms(
            "diagnostics.summary_interval_ms",
            s.summary_interval_ms,
            ms(100),
            "a summary is one log line",
        )?;
        if s.filter.trim().is_empty() {
            return Err(KeyError::new(
                "diagnostics.filter",
                "is empty: use a RUST_LOG-style filter such as \"info\"",
            ));
        }

        let st = &self.status;
        let path_len = st.path.as_os_str().len();
        if path_len == 0 || path_len > 107 {
            return Err(KeyError::new(
                "status.path",
                format!(
                    "{:?} must be 1..=107 bytes long (the size of a Unix socket address)",
                    st.path
                ),
            ));
        }
        if let Some(group) = &st.control_group
            && !valid_group(group)
        {
            return Err(KeyError::new(
                "status.control_group",
                format!(
                    "{group:?} is not a group name (letters, digits, '_', '-', at most 32) or a numeric gid"
                ),
            ));
        }
        if let Some(group) = &st.group
            && !valid_group(group)
        {
            return Err(KeyError::new(
                "status.group",
                format!(
                    "{group:?} is not a group name (letters, digits, '_', '-', at most 32) or a numeric gid"
                ),
            ));
        }

        self.check_recorder(period)?;

        let (drive_bus_load, sensor_bus_load) = crate::convert::bus_loads(self)?;
        Ok(ConfigSummary {
            drive_bus_load,
            sensor_bus_load,
            shared_bus: shared,
            control_period: period,
        })
    }

    fn check_recorder(&self, period: Duration) -> Result<(), KeyError> {
        let r = &self.recorder;
        if !(1..=600).contains(&r.seconds) {
            return Err(KeyError::new(
                "recorder.seconds",
                format!("{} is not in 1..=600 (the rings stay in memory)", r.seconds),
            ));
        }
        if r.directory.as_os_str().is_empty() {
            return Err(KeyError::new(
                "recorder.directory",
                "is empty: name the directory recordings go to",
            ));
        }
        let interval = ms(r.snapshot_interval_ms);
        if interval < period || interval > Duration::from_secs(r.seconds) {
            return Err(KeyError::new(
                "recorder.snapshot_interval_ms",
                format!(
                    "{} ms must lie between one control period ({period:?}) and recorder.seconds ({} s)",
                    r.snapshot_interval_ms, r.seconds
                ),
            ));
        }
        if r.post_trigger_ms > 10_000 {
            return Err(KeyError::new(
                "recorder.post_trigger_ms",
                format!(
                    "{} ms is more than 10000: the recording of a stop would wait too long",
                    r.post_trigger_ms
                ),
            ));
        }
        Ok(())
    }

    fn check_safety(&self, period: Duration) -> Result<(), KeyError> {
        let s = &self.safety;
        at_least_ms(
            "safety.arm_hold_ms",
            s.arm_hold_ms,
            ms(100),
            "arming must be a deliberate grip, not a touch",
        )?;
        positive("safety.hands_off_n", s.hands_off_n)?;
        positive("safety.hands_on_n", s.hands_on_n)?;
        if s.hands_off_n >= s.hands_on_n {
            return Err(KeyError::new(
                "safety.hands_off_n",
                format!(
                    "{} N must be below safety.hands_on_n ({} N): the difference is the hysteresis",
                    s.hands_off_n, s.hands_on_n
                ),
            ));
        }
        at_least_ms(
            "safety.hands_off_after_ms",
            s.hands_off_after_ms,
            period,
            "one control period",
        )?;
        let limits = &self.controller.limits;
        let ramp = Duration::from_secs_f64(limits.max_speed / limits.stop_deceleration);
        at_least_ms(
            "safety.stop_timeout_ms",
            s.stop_timeout_ms,
            ramp,
            "the controlled stop from controller.limits.max_speed at controller.limits.stop_deceleration",
        )?;
        positive("safety.standstill_rad_s", s.standstill_rad_s)?;
        let pair_period = match self.jr3.mode {
            Jr3Mode::Sync => period,
            Jr3Mode::Async => Duration::from_micros(self.jr3.async_period_us),
        };
        at_least_ms(
            "safety.jr3_stale_ms",
            s.jr3_stale_ms,
            pair_period * 2,
            "two JR3 sample periods (jr3.mode, jr3.async_period_us or control_thread.period_us)",
        )?;
        if !(1..=crate::safety::MAX_COUNTER_GAPS as u32).contains(&s.jr3_max_counter_gaps) {
            return Err(KeyError::new(
                "safety.jr3_max_counter_gaps",
                format!(
                    "{} is outside 1..={}",
                    s.jr3_max_counter_gaps,
                    crate::safety::MAX_COUNTER_GAPS
                ),
            ));
        }
        at_least_ms(
            "safety.jr3_counter_gap_window_ms",
            s.jr3_counter_gap_window_ms,
            pair_period * 2,
            "two JR3 sample periods",
        )?;
        let scan = self.laser.model.scan_period();
        at_least_ms(
            "safety.laser_stale_ms",
            s.laser_stale_ms,
            scan * 2,
            "two scan periods of laser.model",
        )?;
        at_least_ms(
            "safety.feet_stale_ms",
            s.feet_stale_ms,
            scan * 2,
            "two scan periods of laser.model: an estimate comes with each scan",
        )?;
        at_least_ms(
            "safety.control_stale_ms",
            s.control_stale_ms,
            period * 2,
            "two control periods",
        )?;
        if s.max_consecutive_overruns == 0 {
            return Err(KeyError::new(
                "safety.max_consecutive_overruns",
                "0 must be at least 1",
            ));
        }
        Ok(())
    }
}

fn valid_group(group: &str) -> bool {
    if !group.is_empty() && group.bytes().all(|b| b.is_ascii_digit()) {
        return group.parse::<u32>().is_ok();
    }
    let mut bytes = group.bytes();
    matches!(bytes.next(), Some(b) if b.is_ascii_alphabetic() || b == b'_')
        && group.len() <= 32
        && bytes.all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}
