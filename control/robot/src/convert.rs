//! The one place where this crate meets the drivers', the controller's and the runtime's own
//! types: the configuration turned into each part's config, and the runtime's cycle records
//! turned into the plain inputs of the safety monitor and the health summary.
//!
//! Everything else in this crate uses its own types (the [`RobotConfig`] sections, the
//! [`HealthSnapshot`](crate::HealthSnapshot), [`CycleSample`]), so that a change of a driver's
//! API is adapted here and nowhere else.

use std::time::Duration;

use rollator_can::bus_load::{FrameFormat, Schedule, Stuffing};
use rollator_canopen::BusConfig;
use rollator_canopen::NodeId;
use rollator_canopen::{
    DriveConfig, DriveUnits, DriveWatchdog, VelocityMode as CanopenVelocityMode,
    VelocityUnit as CanopenVelocityUnit,
};
use rollator_control::{ControllerConfig, DriveGeometry, Policy, StopReason};
use rollator_feet_tracking::{FeetTrackerConfig, LaserPose};
use rollator_jr3::{
    Cutoff, HandleConfig, Jr3Config, Rotation, SensorMount, StreamMode, SyncSource,
};
use rollator_runtime::{CycleConfig, CycleRecord, CycleReport, RealtimeConfig, RuntimeState};

use crate::config::error::KeyError;
use crate::config::{Drive, Jr3Mode, Jr3Sensor, RobotConfig, VelocityMode, VelocityUnit};
use crate::safety::{BusState, ControlThreadHealth, DriveHealth, Jr3Health, Side};
use crate::summary::{ControllerMode, CycleSample};

/// Sets the values that one section owns for every part: the controller's period and wheel
/// geometry, the tracker's laser pose.
pub(crate) fn fill_derived(config: &mut RobotConfig) {
    config.controller.control_period = config.control_period().as_secs_f64();
    config.controller.drive = DriveGeometry {
        wheel_radius: config.drives.wheel_radius_m,
        track_width: config.drives.track_width_m,
        max_wheel_speed: config.drives.max_wheel_speed_rad_s,
        velocity_time_constant: config.drives.velocity_time_constant_s,
    };
    let mount = config.laser.mount;
    config.feet.laser = LaserPose {
        x_m: mount.x_m,
        y_m: mount.y_m,
        yaw_rad: mount.yaw_rad,
    };
}

/// The controller's configuration (period and geometry from their sections).
pub fn controller_config(config: &RobotConfig) -> ControllerConfig {
    let mut config = config.clone();
    fill_derived(&mut config);
    config.controller
}

/// The feet tracker's configuration (laser pose from `laser.mount`).
pub fn feet_tracker_config(config: &RobotConfig) -> FeetTrackerConfig {
    let mut config = config.clone();
    fill_derived(&mut config);
    config.feet
}

fn node_id(key: &str, raw: u8) -> Result<NodeId, KeyError> {
    NodeId::new(raw)
        .ok_or_else(|| KeyError::new(key, format!("{raw} is not a CANopen node id (1..=127)")))
}

fn drive_config(name: &str, drive: &Drive, config: &RobotConfig) -> Result<DriveConfig, KeyError> {
    let node = node_id(&format!("drives.{name}.node"), drive.node)?;
    let mut d = DriveConfig::new(name, node);
    d.mode = match config.drives.mode {
        VelocityMode::Csv => CanopenVelocityMode::CyclicSyncVelocity,
        VelocityMode::Pv => CanopenVelocityMode::ProfileVelocity,
    };
    d.units = DriveUnits {
        gear_ratio: drive.gear_ratio,
        counts_per_motor_rev: drive.counts_per_motor_rev,
        velocity_unit: match drive.velocity_unit {
            VelocityUnit::CountsPerSecond => CanopenVelocityUnit::CountsPerSecond,
            VelocityUnit::MotorRpm => CanopenVelocityUnit::MotorRpm,
            VelocityUnit::PerMotorRadPerSecond(k) => CanopenVelocityUnit::PerMotorRadPerSecond(k),
        },
        sign: f64::from(drive.sign),
        motor_rated_torque: drive.motor_rated_torque_nm,
    };
    d.max_wheel_speed = config.drives.max_wheel_speed_rad_s;
    d.watchdog = if drive.watchdog_waived {
        DriveWatchdog::Waived
    } else {
        DriveWatchdog::Required {
            timeout: Duration::from_millis(drive.watchdog_timeout_ms),
        }
    };
    d.quick_stop_option = drive.quick_stop_option;
    d.abort_connection_option = drive.abort_connection_option;
    d.quick_stop_deceleration = match config.drives.quick_stop_mps2 {
        Some(bound) => Some(quick_stop_ramp(bound, config, &d.units)),
        None => drive.quick_stop_deceleration,
    };
    d.heartbeat_period = Duration::from_millis(drive.heartbeat_period_ms);
    d.heartbeat_timeout = Duration::from_millis(drive.heartbeat_timeout_ms);
    d.boot_timeout = Duration::from_millis(drive.boot_timeout_ms);
    d.enable_timeout = Duration::from_millis(drive.enable_timeout_ms);
    d.command_timeout = Duration::from_millis(drive.command_timeout_ms);
    d.feedback_timeout = Duration::from_millis(drive.feedback_timeout_ms);
    // The master's own disable (a lost heartbeat, a drive out of Operational) waits for the
    // standstill the safety monitor uses.
    d.standstill_wheel_speed = config.safety.standstill_rad_s;
    d.sdo = rollator_canopen::SdoClientConfig {
        timeout: Duration::from_millis(drive.sdo_timeout_ms),
        retries: 2,
    };
    Ok(d)
}

/// 0x6085 (drive velocity units per second) for a robot quick stop bound of `bound_mps2` at
/// the rim: `drives.quick_stop_tracking_margin` below it.
pub fn quick_stop_ramp(bound_mps2: f64, config: &RobotConfig, units: &DriveUnits) -> u32 {
    let wheel_rad_s2 = bound_mps2 * (1.0 - config.drives.quick_stop_tracking_margin)
        / config.drives.wheel_radius_m;
    (wheel_rad_s2 * units.velocity_scale().abs())
        .round()
        .clamp(1.0, f64::from(u32::MAX)) as u32
}

/// The CANopen bus of the two drives: master, SYNC at the control period, both drives.
pub(crate) fn try_drive_bus_config(config: &RobotConfig) -> Result<BusConfig, KeyError> {
    let drives = vec![
        drive_config("left", &config.drives.left, config)?,
        drive_config("right", &config.drives.right, config)?,
    ];
    let mut bus = BusConfig::new(drives);
    bus.master_node = node_id("drives.master_node", config.drives.master_node)?;
    bus.sync_period = config.control_period();
    bus.master_heartbeat_period = Duration::from_millis(config.drives.master_heartbeat_ms);
    bus.bitrate = config.buses.drives.bitrate;
    bus.max_bus_load = config.buses.drives.max_load;
    Ok(bus)
}

/// The CANopen bus of the two drives (for a configuration that passed its checks).
pub fn drive_bus_config(config: &RobotConfig) -> BusConfig {
    try_drive_bus_config(config).expect("a checked configuration has valid node ids")
}

fn jr3_mode(config: &RobotConfig) -> StreamMode {
    let cutoff = Cutoff::from_hz(config.jr3.cutoff_hz).unwrap_or(Cutoff::NONE);
    match config.jr3.mode {
        // The control thread sends the sensor bus's SYNC: the driver only listens.
        Jr3Mode::Sync => StreamMode::Sync {
            cutoff,
            source: SyncSource::Bus {
                period: config.control_period(),
            },
        },
        Jr3Mode::Async => StreamMode::Async {
            cutoff,
            period: Duration::from_micros(config.jr3.async_period_us),
        },
    }
}

fn jr3_sensor(config: &RobotConfig, side: Side) -> &Jr3Sensor {
    match side {
        Side::Left => &config.jr3.left,
        Side::Right => &config.jr3.right,
    }
}

fn jr3_node(sensor: &Jr3Sensor) -> rollator_jr3::NodeId {
    rollator_jr3::NodeId::new(sensor.node).expect("a checked configuration has valid JR3 ids")
}

/// The driver configuration of one handle sensor.
pub fn jr3_config(config: &RobotConfig, side: Side) -> Jr3Config {
    let sensor = jr3_sensor(config, side);
    let mut c = Jr3Config::new(jr3_node(sensor), jr3_mode(config));
    c.ack_timeout = Duration::from_millis(config.jr3.ack_timeout_ms);
    c.settle_before_zero = Duration::from_millis(config.jr3.settle_before_zero_ms);
    c.zero_on_init = true;
    c.stale_after = Duration::from_millis(config.safety.jr3_stale_ms);
    c.near_saturation = config.jr3.near_saturation_counts;
    c
}

/// The handle force estimator's configuration: mounts, dead-bands, the hands-off rule.
pub fn handle_config(config: &RobotConfig) -> HandleConfig {
    let mount = |side| {
        let s = jr3_sensor(config, side);
        let [roll, pitch, yaw] = s.rotation_rpy_rad;
        SensorMount {
            node: jr3_node(s),
            position_m: s.position_m,
            rotation: Rotation::from_rpy(roll, pitch, yaw),
        }
    };
    HandleConfig {
        left: mount(Side::Left),
        right: mount(Side::Right),
        deadband_force_n: config.jr3.deadband_force_n,
        deadband_moment_nm: config.jr3.deadband_moment_nm,
        hands_off_vertical_n: config.safety.hands_off_n,
        hands_off_after: Duration::from_millis(config.safety.hands_off_after_ms),
        stale_after: Duration::from_millis(config.safety.jr3_stale_ms),
    }
}

/// The laser driver's configuration.
pub fn laser_driver_config(config: &RobotConfig) -> rollator_scip::DriverConfig {
    let l = &config.laser;
    rollator_scip::DriverConfig {
        steps: l.steps.map(|[first, last]| (first, last)),
        cluster: l.cluster,
        reply_timeout: Duration::from_millis(l.reply_timeout_ms),
        stall_timeout: l.stall_timeout_ms.map(Duration::from_millis),
        ..rollator_scip::DriverConfig::default()
    }
}

/// The control cycle's input age limits and deadline policy.
pub fn cycle_config(config: &RobotConfig) -> CycleConfig {
    let odometry = config
        .drives
        .left
        .feedback_timeout_ms
        .max(config.drives.right.feedback_timeout_ms);
    CycleConfig {
        handle_timeout: Duration::from_millis(config.safety.jr3_stale_ms),
        feet_timeout: match config.controller.policy {
            Policy::Nominal => None,
            _ => Some(Duration::from_secs_f64(
                config.controller.estimator.feet_timeout,
            )),
        },
        odometry_timeout: Duration::from_millis(odometry),
        overrun_latch_after: config.safety.max_consecutive_overruns,
    }
}

/// How the control thread is made real-time.
pub fn realtime_config(config: &RobotConfig) -> RealtimeConfig {
    let t = &config.control_thread;
    RealtimeConfig {
        priority: t.priority,
        cpu: t.cpu,
        lock_memory: t.lock_memory,
        allow_non_realtime: t.allow_non_realtime,
        ..RealtimeConfig::default()
    }
}

/// The periodic schedule of the JR3 sensors: two 8-byte frames per sample and sensor, and
/// the SYNC that the control thread sends in sync mode (unless `with_sync` is false because
/// the drive bus's schedule counts it already).
fn jr3_schedule(config: &RobotConfig, mut schedule: Schedule, with_sync: bool) -> Schedule {
    let data = FrameFormat::STANDARD_DATA;
    let pair_period = match config.jr3.mode {
        Jr3Mode::Sync => {
            if with_sync {
                schedule = schedule.with(data, 0, config.control_period());
            }
            config.control_period()
        }
        Jr3Mode::Async => Duration::from_micros(config.jr3.async_period_us),
    };
    schedule.with_n(4, data, 8, pair_period)
}

/// The average loads of the drive bus and the sensor bus (fractions); refused when a bus is
/// over its `max_load` or one control cycle cannot carry its frames.
pub(crate) fn bus_loads(config: &RobotConfig) -> Result<(f64, f64), KeyError> {
    let bus = try_drive_bus_config(config)?;
    let budget = bus.validate().map_err(|e| {
        let reason = e.to_string();
        KeyError::new("buses.drives", reason).with_source(e)
    })?;
    let drive_load = budget.load.fraction();
    if config.buses.drives.same_bus(&config.buses.sensors) {
        let schedule = rollator_canopen::bus_schedule(
            &bus.drives,
            bus.sync_period,
            bus.sync_counter.is_some(),
            bus.master_heartbeat_period,
        );
        let schedule = jr3_schedule(config, schedule, false);
        let load = schedule_load("buses.drives", &schedule, &config.buses.drives)?;
        return Ok((load, load));
    }
    let schedule = jr3_schedule(config, Schedule::new(), true);
    let sensor_load = schedule_load("buses.sensors", &schedule, &config.buses.sensors)?;
    Ok((drive_load, sensor_load))
}

fn schedule_load(
    key: &str,
    schedule: &Schedule,
    bus: &crate::config::CanBus,
) -> Result<f64, KeyError> {
    let load = schedule
        .load(bus.bitrate, Stuffing::WorstCase)
        .map_err(|e| KeyError::new(key, e.to_string()).with_source(e))?;
    if !load.is_within(bus.max_load) {
        return Err(KeyError::new(
            format!("{key}.max_load"),
            format!(
                "the periodic schedule needs {:.1} % of {} ({:.0} bit/s of {} bit/s, worst-case stuffing), above the limit of {:.1} %: lower the rate (control_thread.period_us, jr3.async_period_us) or use two buses",
                load.fraction() * 100.0,
                bus.interface,
                load.bits_per_second_used,
                bus.bitrate,
                bus.max_load * 100.0
            ),
        ));
    }
    Ok(load.fraction())
}

/// One cycle record of the diagnostics ring as the health summary counts it.
pub fn cycle_sample(record: &CycleRecord) -> CycleSample {
    CycleSample {
        lateness: record.lateness,
        execution: record.execution,
        overrun: record.overrun,
    }
}

/// The controller's mode in a cycle report.
pub fn controller_mode(report: &CycleReport) -> ControllerMode {
    use rollator_control::ConstraintMode;
    if report.controller.stop.is_some()
        || matches!(
            report.state,
            RuntimeState::Stopping(_) | RuntimeState::Latched(_)
        )
    {
        ControllerMode::Stopping
    } else if report.controller.h1.mode == ConstraintMode::Corrective
        || report.controller.h2.mode == ConstraintMode::Corrective
    {
        ControllerMode::Corrective
    } else {
        ControllerMode::Nominal
    }
}

/// The control thread's part of the safety monitor's snapshot, from its newest cycle report;
/// `reported_at` is when that report's cycle ran (`None` before the first cycle).
pub fn control_thread_health(
    report: &CycleReport,
    reported_at: Option<std::time::Instant>,
) -> ControlThreadHealth {
    ControlThreadHealth {
        last_cycle: if report.cycle == 0 { None } else { reported_at },
        overruns: report.overruns,
        consecutive_overruns: report.consecutive_overruns,
        conflict_stop: report.controller.stop == Some(StopReason::Conflict),
        mode: controller_mode(report),
    }
}

/// One drive's part of the safety monitor's snapshot, from the CANopen master's status and
/// the newest feedback.
pub fn drive_health(
    status: &rollator_canopen::DriveStatus,
    feedback: Option<&rollator_canopen::DriveFeedback>,
) -> DriveHealth {
    use rollator_canopen::Liveness;
    use rollator_canopen::cia402::DriveState;
    DriveHealth {
        enabled: status.state == Some(DriveState::OperationEnabled),
        fault: matches!(
            status.state,
            Some(DriveState::Fault | DriveState::FaultReactionActive)
        ),
        last_emcy: status.last_emcy.map(|(emcy, at)| (emcy.code.0, at)),
        heartbeat_alive: status.heartbeat == Liveness::Alive,
        last_feedback: feedback.map(|f| f.received),
        wheel_speed_rad_s: feedback.map_or(0.0, |f| f.wheel_velocity),
    }
}

/// A bus's error state as the CANopen master tracks it from the error frames.
pub fn drive_bus_state(health: &rollator_canopen::BusHealth) -> BusState {
    use rollator_canopen::ControllerState;
    match health.controller {
        ControllerState::ErrorActive => BusState::ErrorActive,
        ControllerState::Warning => BusState::Warning,
        ControllerState::ErrorPassive => BusState::ErrorPassive,
        ControllerState::BusOff => BusState::BusOff,
    }
}

/// One handle sensor's part of the snapshot: its newest sample, whether it is zeroed (the
/// driver's `Initialised` event since its last start), its pairing counters, and the vertical
/// force on its handle (the estimator's `HandleForces::vertical_n`).
pub fn jr3_health(
    sample: Option<&rollator_jr3::WrenchSample>,
    zeroed: bool,
    pairing: rollator_jr3::PairingStats,
    vertical_force_n: f64,
) -> Jr3Health {
    Jr3Health {
        zeroed,
        last_sample: sample.map(|s| s.received_at),
        saturated: sample.is_some_and(|s| s.saturation.any_saturated()),
        // A pair dropped as a FORCES/MOMENTS mismatch leaves its SYNC (or its counter step)
        // unanswered: `missed_pairs` has it already.
        counter_gaps: pairing.missed_pairs,
        vertical_force_n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_maps_onto_every_part_consistently() {
        let config = RobotConfig::example();
        let controller = controller_config(&config);
        assert_eq!(controller.control_period, 0.001);
        assert_eq!(controller.drive.wheel_radius, 0.1);
        let bus = drive_bus_config(&config);
        assert_eq!(bus.sync_period, Duration::from_millis(1));
        assert_eq!(bus.drives[0].units.sign, 1.0);
        assert_eq!(bus.drives[1].units.sign, -1.0);
        assert_eq!(bus.drives[1].max_wheel_speed, 6.0);
        // The right drive's unit scale is mirrored: forward is forward on both sides.
        assert_eq!(
            bus.drives[0].units.wheel_velocity_to_drive(1.0),
            -bus.drives[1].units.wheel_velocity_to_drive(1.0)
        );
        let jr3 = jr3_config(&config, Side::Left);
        assert_eq!(jr3.node.get(), 11);
        assert!(matches!(
            jr3.mode,
            StreamMode::Sync {
                source: SyncSource::Bus { .. },
                ..
            }
        ));
        let handles = handle_config(&config);
        assert_eq!(handles.right.node.get(), 12);
        assert_eq!(handles.hands_off_vertical_n, 8.0);
        let feet = feet_tracker_config(&config);
        assert_eq!(feet.laser.yaw_rad, std::f64::consts::PI);
        let cycle = cycle_config(&config);
        assert_eq!(cycle.handle_timeout, Duration::from_millis(20));
        assert_eq!(cycle.feet_timeout, Some(Duration::from_millis(250)));
        assert_eq!(cycle.overrun_latch_after, 3);
        assert_eq!(realtime_config(&config).priority, 80);
    }

    #[test]
    fn driver_states_map_onto_the_snapshot() {
        use rollator_canopen::Liveness;
        use rollator_canopen::cia402::DriveState;
        use rollator_canopen::{DrivePhase, DriveStatus, Goal};
        use rollator_canopen::{Emcy, EmcyCode};
        let at = std::time::Instant::now();
        let mut status = DriveStatus {
            name: "left".into(),
            node: NodeId::new(1).unwrap(),
            phase: DrivePhase::Running,
            nmt: None,
            heartbeat: Liveness::Alive,
            state: Some(DriveState::OperationEnabled),
            goal: Goal::Enabled,
            halt: false,
            last_emcy: Some((Emcy::new(EmcyCode(0x8130), 0x11), at)),
            error: None,
            reboots: 0,
            feedback_fresh: true,
            disabling_at_standstill: false,
        };
        let h = drive_health(&status, None);
        assert!(h.enabled && !h.fault && h.heartbeat_alive);
        assert_eq!(h.last_emcy, Some((0x8130, at)));
        assert_eq!(h.last_feedback, None);
        status.state = Some(DriveState::FaultReactionActive);
        status.heartbeat = Liveness::Unknown;
        let h = drive_health(&status, None);
        assert!(!h.enabled && h.fault && !h.heartbeat_alive);

        let stats = rollator_jr3::PairingStats {
            missed_pairs: 3,
            counter_mismatches: 2,
            ..Default::default()
        };
        let j = jr3_health(None, true, stats, -25.0);
        // The 2 mismatched pairs are among the 3 missed: counted once.
        assert_eq!(
            (j.counter_gaps, j.last_sample, j.saturated),
            (3, None, false)
        );
    }

    #[test]
    fn the_quick_stop_bound_sets_both_drives_0x6085_below_it() {
        let mut config = RobotConfig::example();
        let bus = drive_bus_config(&config);
        // 3.0 m/s^2 less 3 % on a 0.1 m wheel: 29.1 rad/s^2; 2000 counts x 30 / 2 pi per
        // wheel rad/s (the mirrored drive's sign does not make it negative).
        let expected = (29.1_f64 * 2000.0 * 30.0 / std::f64::consts::TAU).round() as u32;
        assert_eq!(expected, 277_885);
        for drive in &bus.drives {
            assert_eq!(
                drive.quick_stop_deceleration,
                Some(expected),
                "{}",
                drive.name
            );
        }
        // Without a bound, a drive keeps its own (or the one configured for it).
        config.drives.quick_stop_mps2 = None;
        config.drives.left.quick_stop_deceleration = Some(100_000);
        let bus = drive_bus_config(&config);
        assert_eq!(bus.drives[0].quick_stop_deceleration, Some(100_000));
        assert_eq!(bus.drives[1].quick_stop_deceleration, None);
    }

    #[test]
    fn bus_loads_match_the_published_schedule() {
        let config = RobotConfig::example();
        let (drives, sensors) = bus_loads(&config).unwrap();
        // The canopen crate's own figure for two drives at 1 kHz: 583.75 bits per ms.
        assert!((drives - 0.58375).abs() < 1e-9, "{drives}");
        // SYNC 55 + 4 x 135 bits per ms (README: 540 us on can1 plus the SYNC).
        assert!((sensors - 0.595).abs() < 1e-9, "{sensors}");
    }
}
