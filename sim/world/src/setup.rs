//! A scenario file and a robot configuration made into the configuration the robot program
//! runs in the simulator: the configuration's buses switched to the chosen bus, its laser
//! pointed at the emulator's pty, and the scenario's controller applied.
//!
//! What the scenario decides (the experiment): the controller (`[controller]` of the scenario,
//! with the run's policy), its period (`controller.control_period` becomes
//! `control_thread.period_us`, unless the configuration file sets `control_thread.period_us`
//! itself, as a configuration for a slower machine does), the wheel geometry the controller
//! assumes (`controller.drive` becomes `drives.wheel_radius_m`, `track_width_m`,
//! `max_wheel_speed_rad_s`, `velocity_time_constant_s`), the `[full_stack]` table (laser model
//! and rate, JR3 dead-bands).
//!
//! What the configuration decides (the robot): everything else, including
//! `controller.estimator.feet_timeout`, which belongs to the laser the robot has. One
//! exception follows from the band: the feet tracker's region of interest must reach the legs
//! of a user standing at `d_min`, so `feet.region_of_interest.x_max_m` is moved to
//! `-(d_min - 0.05)` when it stops nearer than that (a scenario's band may be nearer than the
//! configuration's, which the configuration's own check holds for its `d_min`);
//! `[full_stack].feet_region_x_max_m` sets it instead.
//!
//! What the simulator sets: the transports, `laser.device`, `control_thread.allow_non_realtime
//! = true` (no root needed) and `status.enabled = false` (the program's state is read in
//! process).

use std::path::{Path, PathBuf};

use rollator_robot::{ConfigError, LaserModel, RobotConfig, Transport};
use rollator_sim::{FullStackLaser, PolicyChoice, Scenario, config_for};

/// The reference robot's configuration file, `control/robot/rollator.toml`.
pub const REFERENCE_CONFIG: &str = include_str!("../../../control/robot/rollator.toml");

/// How far inside the tracker's region the legs of a user at `d_min` are kept, m: what the
/// robot's configuration checks ([`rollator_robot::FEET_REGION_MARGIN_M`]).
pub const LEGS_INSIDE_M: f64 = rollator_robot::FEET_REGION_MARGIN_M;

/// Which buses the simulated robot uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusChoice {
    /// The in-process bus with bit timing (one per interface name of the configuration).
    Virtual,
    /// SocketCAN interfaces for the drive bus and the sensor bus (e.g. `vcan0`, `vcan1`).
    SocketCan {
        /// The drive bus's interface.
        drives: String,
        /// The sensor bus's interface.
        sensors: String,
    },
}

/// A robot configuration as read, with the keys its file set (to tell a default from a value
/// the file chose).
#[derive(Debug, Clone)]
pub struct BaseConfig {
    /// The parsed, checked configuration.
    pub config: RobotConfig,
    /// Where it came from (a path, or the reference robot).
    pub origin: String,
    /// The file sets `control_thread.period_us` itself.
    pub sets_period: bool,
}

/// Why the simulated robot's configuration could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The configuration file could not be read.
    #[error("cannot read robot configuration {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The configuration file, or the configuration with the scenario applied, is refused;
    /// the error names the key.
    #[error("{context}: {source}")]
    Config {
        /// What was being checked.
        context: String,
        /// The configuration's refusal.
        #[source]
        source: Box<ConfigError>,
    },
}

impl BaseConfig {
    /// The reference robot (`control/robot/rollator.toml`).
    pub fn reference() -> Self {
        Self::parse(
            REFERENCE_CONFIG,
            "the reference robot (control/robot/rollator.toml)",
        )
        .expect("the reference configuration is valid")
    }

    /// Reads and checks a configuration file.
    pub fn load(path: &Path) -> Result<Self, SetupError> {
        let text = std::fs::read_to_string(path).map_err(|source| SetupError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks configuration text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, SetupError> {
        let config = RobotConfig::parse(text, origin).map_err(|source| SetupError::Config {
            context: format!("robot configuration {origin}"),
            source: Box::new(source),
        })?;
        let sets_period = text
            .parse::<toml::Table>()
            .ok()
            .and_then(|t| t.get("control_thread")?.get("period_us").cloned())
            .is_some();
        Ok(BaseConfig {
            config,
            origin: origin.to_string(),
            sets_period,
        })
    }

    /// The configuration of `scenario`'s `[full_stack].config` (relative to `scenario_file`),
    /// else the reference robot.
    pub fn for_scenario(scenario: &Scenario, scenario_file: &Path) -> Result<Self, SetupError> {
        match scenario.full_stack.config_path(scenario_file) {
            Some(path) => Self::load(&path),
            None => Ok(Self::reference()),
        }
    }
}

/// The laser rate of a scenario: `[full_stack].laser_rate_hz`, else `sensor.rate_hz` rounded.
pub fn laser_rate_hz(scenario: &Scenario) -> u32 {
    scenario
        .full_stack
        .laser_rate_hz
        .unwrap_or_else(|| scenario.sensor.rate_hz.round().clamp(1.0, 1000.0) as u32)
}

/// The configuration the robot program runs for `scenario` under `policy`, on `bus`, its laser
/// at `laser_device` (see the module docs for who decides what).
pub fn robot_config(
    base: &BaseConfig,
    scenario: &Scenario,
    policy: PolicyChoice,
    bus: &BusChoice,
    laser_device: &Path,
) -> Result<RobotConfig, SetupError> {
    let mut config = base.config.clone();
    match bus {
        BusChoice::Virtual => {
            config.buses.drives.transport = Transport::Virtual;
            config.buses.sensors.transport = Transport::Virtual;
        }
        BusChoice::SocketCan { drives, sensors } => {
            config.buses.drives.transport = Transport::Socketcan;
            config.buses.drives.interface = drives.clone();
            config.buses.sensors.transport = Transport::Socketcan;
            config.buses.sensors.interface = sensors.clone();
        }
    }
    config.laser.device = laser_device.to_owned();
    if let Some(model) = scenario.full_stack.laser_model {
        config.laser.model = match model {
            FullStackLaser::Urg => LaserModel::Urg,
            FullStackLaser::Utm => LaserModel::Utm,
        };
    }
    if let Some(steps) = config.laser.steps {
        let (first, last) = config.laser.model.step_range();
        if steps[0] < first || steps[1] > last {
            config.laser.steps = None;
        }
    }

    let controller = config_for(scenario, policy);
    let feet_timeout = config.controller.estimator.feet_timeout;
    config.controller = controller;
    config.controller.estimator.feet_timeout = feet_timeout;
    if !base.sets_period {
        config.control_thread.period_us = (controller.control_period * 1e6).round() as u64;
    }
    let drive = controller.drive;
    config.drives.wheel_radius_m = drive.wheel_radius;
    config.drives.track_width_m = drive.track_width;
    config.drives.max_wheel_speed_rad_s = drive.max_wheel_speed;
    config.drives.velocity_time_constant_s = drive.velocity_time_constant;

    let fs = &scenario.full_stack;
    let roi = &mut config.feet.region_of_interest;
    match fs.feet_region_x_max_m {
        Some(x) => roi.x_max_m = x,
        None => {
            let near_edge = LEGS_INSIDE_M - controller.distance.d_min;
            if roi.x_max_m < near_edge {
                tracing::info!(
                    from = roi.x_max_m,
                    to = near_edge,
                    "feet.region_of_interest.x_max_m moved so that legs at the band's near edge (d_min = {} m) stay in the region",
                    controller.distance.d_min
                );
                roi.x_max_m = near_edge;
            }
        }
    }
    if let Some(band) = fs.jr3_deadband_force_n {
        config.jr3.deadband_force_n = band;
    }
    if let Some(band) = fs.jr3_deadband_moment_nm {
        config.jr3.deadband_moment_nm = band;
    }
    config.control_thread.allow_non_realtime = true;
    config.status.enabled = false;
    config.validate().map_err(|source| SetupError::Config {
        context: format!(
            "{} with scenario {} ({policy}) applied",
            base.origin, scenario.name
        ),
        source: Box::new(source),
    })?;
    // The controller's period is the control thread's (the program derives it the same way).
    config.controller.control_period = config.control_period().as_secs_f64();
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(format!("{name}.toml"));
        Scenario::load(&path).unwrap()
    }

    #[test]
    fn the_reference_robot_runs_the_scenarios_controller_on_the_chosen_bus() {
        let base = BaseConfig::reference();
        assert!(!base.sets_period);
        let fall = scenario("forward-fall");
        let device = Path::new("/tmp/sim/laser");
        let config = robot_config(
            &base,
            &fall,
            PolicyChoice::Modified,
            &BusChoice::Virtual,
            device,
        )
        .unwrap();
        assert_eq!(config.buses.drives.transport, Transport::Virtual);
        assert_ne!(
            config.buses.drives.interface,
            config.buses.sensors.interface
        );
        assert_eq!(config.laser.device, device);
        assert_eq!(config.controller.policy, rollator_control::Policy::Modified);
        assert_eq!(config.controller.distance.d_max, 0.8);
        assert_eq!(config.controller.limits.max_speed, 1.5);
        // The scenario's wheels: room for the runaway of the forward fall (15 rad/s).
        assert_eq!(config.drives.max_wheel_speed_rad_s, 15.0);
        assert_eq!(config.controller.drive.max_wheel_speed, 15.0);
        assert_eq!(config.drives.velocity_time_constant_s, 0.03);
        assert_eq!(config.control_thread.period_us, 1000);
        // The laser's: the robot's, not the controller's default.
        assert_eq!(config.controller.estimator.feet_timeout, 0.25);
        assert_eq!(config.jr3.deadband_force_n, 0.0);
        // The tracker reaches the legs of a user at d_min = 0.1 m, with 5 cm of room.
        assert!((config.feet.region_of_interest.x_max_m + 0.05).abs() < 1e-12);
        assert!(config.control_thread.allow_non_realtime && !config.status.enabled);
        // The hardware keys stay the robot's.
        assert_eq!((config.drives.left.node, config.drives.right.node), (1, 2));
        assert_eq!(config.laser.model, LaserModel::Urg);
        assert_eq!(laser_rate_hz(&fall), 120);

        let vcan = BusChoice::SocketCan {
            drives: "vcan0".into(),
            sensors: "vcan1".into(),
        };
        let config = robot_config(&base, &fall, PolicyChoice::Nominal, &vcan, device).unwrap();
        assert_eq!(config.buses.drives.transport, Transport::Socketcan);
        assert_eq!(config.buses.sensors.interface, "vcan1");
        assert_eq!(config.controller.policy, rollator_control::Policy::Nominal);
    }

    #[test]
    fn a_configuration_that_sets_its_period_keeps_it() {
        let slow = REFERENCE_CONFIG.replace("# period_us = 1000 ", "period_us = 5000 ");
        assert_ne!(slow, REFERENCE_CONFIG, "the reference file shows period_us");
        let base = BaseConfig::parse(&slow, "slow.toml").unwrap();
        assert!(base.sets_period);
        let config = robot_config(
            &base,
            &scenario("paper-fig4"),
            PolicyChoice::Smooth,
            &BusChoice::Virtual,
            Path::new("/tmp/l"),
        )
        .unwrap();
        assert_eq!(config.control_thread.period_us, 5000);
        assert_eq!(config.controller.control_period, 0.005);
    }

    #[test]
    fn a_scenario_the_robot_refuses_is_reported_by_key() {
        let mut fall = scenario("forward-fall");
        // A stop ramp (1.5 m/s at 0.1 m/s^2) far longer than the robot's stop timeout.
        fall.controller.limits.stop_deceleration = 0.1;
        let error = robot_config(
            &BaseConfig::reference(),
            &fall,
            PolicyChoice::Modified,
            &BusChoice::Virtual,
            Path::new("/tmp/l"),
        )
        .unwrap_err()
        .to_string();
        assert!(error.contains("safety.stop_timeout_ms"), "{error}");
        assert!(error.contains("forward-fall"), "{error}");
    }
}
