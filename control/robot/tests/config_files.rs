//! The robot configuration file: the example, the defaults, and bad files refused by key.

use rollator_robot::{ConfigError, RobotConfig, defaults_toml};

fn example_text() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/rollator.toml")).unwrap()
}

#[test]
fn the_example_file_is_the_reference_robot() {
    let config = RobotConfig::parse(&example_text(), "rollator.toml").unwrap();
    assert_eq!(config, RobotConfig::example());
    let summary = config.validate().unwrap();
    assert!(!summary.shared_bus);
    assert!((summary.drive_bus_load - 0.58375).abs() < 1e-9);
}

#[test]
fn defaults_parse_back_to_the_same_file() {
    let text = defaults_toml();
    let parsed = RobotConfig::parse(&text, "defaults").unwrap();
    assert_eq!(parsed, RobotConfig::example());
    // Printing what was read gives the same text again.
    assert_eq!(rollator_robot::defaults_toml(), text);
    // Every key without a default is marked in it, and every value of the reference robot that
    // is not the owning type's default.
    let marks = text.matches("# required (no default)").count();
    assert_eq!(marks, rollator_robot::REQUIRED_KEYS.len());
    let marks = text.matches("# set for the reference robot").count();
    assert_eq!(marks, rollator_robot::REFERENCE_OVERRIDES.len());
}

/// `(table, key)` of every `key = value` line, commented out or not.
fn keys_of(text: &str) -> Vec<(String, String)> {
    let mut table = String::new();
    let mut keys = Vec::new();
    for line in text.lines() {
        let line = line.trim_start_matches('#').trim();
        if let Some(header) = line.strip_prefix('[').and_then(|l| l.split_once(']')) {
            table = header.0.to_string();
        } else if let Some((key, _)) = line.split_once(" = ")
            && !key.contains(' ')
        {
            keys.push((table.clone(), key.to_string()));
        }
    }
    keys
}

#[test]
fn the_example_file_documents_every_key() {
    let documented = keys_of(&example_text());
    for (table, key) in keys_of(&defaults_toml()) {
        // drives.right refers to drives.left for its optional keys.
        let table = if table == "drives.right" {
            "drives.left".to_string()
        } else {
            table
        };
        assert!(
            documented.contains(&(table.clone(), key.clone())),
            "{table}.{key} is not in control/robot/rollator.toml"
        );
    }
}

/// A change to the reference robot's file.
enum Edit {
    /// Set a dotted key to a TOML value.
    Set(&'static str, &'static str),
    /// Remove a dotted key.
    Remove(&'static str),
}

fn edited(edits: &[Edit]) -> String {
    let mut root: toml::Table = toml::from_str(&defaults_toml()).unwrap();
    for edit in edits {
        let (path, value) = match edit {
            Edit::Set(path, value) => {
                let v: toml::Table = toml::from_str(&format!("v = {value}")).unwrap();
                (*path, Some(v["v"].clone()))
            }
            Edit::Remove(path) => (*path, None),
        };
        let mut parts: Vec<&str> = path.split('.').collect();
        let last = parts.pop().unwrap();
        let mut table = &mut root;
        for part in parts {
            table = table
                .entry(part)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .unwrap();
        }
        match value {
            Some(v) => {
                table.insert(last.to_string(), v);
            }
            None => {
                table.remove(last);
            }
        }
    }
    toml::to_string(&root).unwrap()
}

/// A socket path longer than a Unix socket address can hold.
const LONG_PATH: &str = "\"/run/rollator/this-name-is-far-too-long-for-a-unix-socket-address-because-sun-path-holds-108-bytes-and-no-more-than-that.sock\"";

#[test]
fn bad_files_are_refused_naming_the_key() {
    use Edit::{Remove, Set};
    #[rustfmt::skip]
    let cases: Vec<(&[Edit], &str, &str)> = vec![
        // (edits, the key named, a part of the reason)
        (&[Set("drives.left.node", "0")], "drives.left.node", "0 is not a CANopen node id"),
        (&[Set("drives.left.node", "300")], "drives.left.node", "u8"),
        (&[Set("drives.right.node", "1")], "drives.right.node", "also drives.left.node"),
        (&[Set("drives.left.node", "127")], "drives.left.node", "also drives.master_node"),
        (&[Set("drives.left.nod", "3")], "drives.left.nod", "unknown key"),
        (&[Remove("drives.left.sign")], "drives.left.sign", "required"),
        (&[Set("drives.left.sign", "2")], "drives.left.sign", "must be 1, or -1"),
        (&[Set("drive.left.node", "1")], "drive", "unknown key"),
        (&[Set("drives.master_node", "128")], "drives.master_node", "not a CANopen node id"),
        (&[Set("drives.left.gear_ratio", "0.0")], "drives.left.gear_ratio", "positive"),
        (&[Set("drives.left.velocity_unit", "{ per_motor_rad_per_second = -1.0 }")],
            "drives.left.velocity_unit.per_motor_rad_per_second", "positive"),
        (&[Set("drives.left.velocity_unit", "\"furlongs\"")], "drives.left.velocity_unit", "unknown variant"),
        (&[Set("drives.left.watchdog_timeout_ms", "20")], "drives.left.watchdog_timeout_ms", "master's heartbeat"),
        (&[Set("drives.left.abort_connection_option", "0")], "drives.left.abort_connection_option", "does not stop"),
        (&[Set("drives.left.heartbeat_timeout_ms", "20")], "drives.left.heartbeat_timeout_ms", "must exceed"),
        (&[Set("drives.right.quick_stop_option", "2")], "drives.right.quick_stop_option", "cannot hold"),
        (&[Set("drives.wheel_radius_m", "-0.1")], "drives.wheel_radius_m", "positive"),
        (&[Set("buses.drives.interface", "\"\"")], "buses.drives.interface", "empty"),
        (&[Set("buses.drives.interface", "\"can0/x\"")], "buses.drives.interface", "not a Linux interface name"),
        (&[Set("buses.drives.interface", "\"a-very-long-can-name\"")], "buses.drives.interface", "15 bytes"),
        (&[Remove("buses.sensors.interface")], "buses.sensors.interface", "required"),
        (&[Set("buses.drives.bitrate", "2000000")], "buses.drives.bitrate", "not a classic CAN bitrate"),
        (&[Set("buses.drives.bitrate", "\"fast\"")], "buses.drives.bitrate", "invalid type"),
        (&[Set("buses.drives.max_load", "1.5")], "buses.drives.max_load", "fraction"),
        (&[Set("buses.drives.transport", "\"usb\"")], "buses.drives.transport", "unknown variant"),
        // One interface for both buses: node ids across drives, master and sensors.
        (&[Set("buses.sensors.interface", "\"can-drives\""), Set("jr3.left.node", "2")],
            "jr3.left.node", "function code"),
        (&[Set("buses.sensors.interface", "\"can-drives\""), Set("buses.sensors.bitrate", "500000")],
            "buses.sensors.bitrate", "differs from buses.drives.bitrate"),
        (&[Set("jr3.right.node", "11")], "jr3.right.node", "also jr3.left.node"),
        (&[Set("jr3.left.node", "200")], "jr3.left.node", "not a JR3 node id"),
        (&[Set("jr3.left.position_m", "[0.0, 0.0]")], "jr3.left.position_m", "length"),
        (&[Set("jr3.left.rotation_rpy_rad", "[nan, 0.0, 0.0]")], "jr3.left.rotation_rpy_rad[0]", "finite"),
        (&[Set("jr3.cutoff_hz", "1000.0")], "jr3.cutoff_hz", "not a firmware cutoff"),
        (&[Set("jr3.mode", "\"stream\"")], "jr3.mode", "unknown variant"),
        (&[Remove("jr3.right")], "jr3.right", "required"),
        // Bus budgets, with the canopen crate's and the bus-load calculator's figures.
        (&[Set("control_thread.period_us", "700")], "buses.drives", "exceeds the limit of 70.0 %"),
        (&[Set("control_thread.period_us", "900")], "buses.drives", "busiest control cycle"),
        (&[Set("jr3.mode", "\"async\""), Set("jr3.async_period_us", "250")], "buses.sensors.max_load", "above the limit"),
        // The control period against the other periods.
        (&[Set("control_thread.period_us", "20000")], "drives.left.feedback_timeout_ms", "two control periods"),
        (&[Set("drives.right.sdo_timeout_ms", "0")], "drives.right.sdo_timeout_ms", "a positive time"),
        (&[Set("drives.left.sdo_timeout_ms", "60000")], "drives.left.sdo_timeout_ms", "at most 10000"),
        (&[Set("control_thread.period_us", "50")], "control_thread.period_us", "outside"),
        (&[Set("control_thread.priority", "0")], "control_thread.priority", "SCHED_FIFO"),
        (&[Set("jr3.mode", "\"async\""), Set("jr3.async_period_us", "15000")], "safety.jr3_stale_ms", "two JR3 sample periods"),
        // The controller's own validation, by the keys of this file.
        (&[Set("controller.distance.d_min", "0.9")], "controller.distance.d_max", "must be greater than distance.d_min"),
        (&[Set("controller.admittance.linear_mass", "50.0")], "controller.admittance.linear_mass", "10..=30"),
        (&[Set("controller.policy", "\"fancy\"")], "controller.policy", "unknown variant"),
        (&[Set("controller.limits.max_sped", "1.0")], "controller.limits.max_sped", "unknown key"),
        (&[Set("controller.control_period", "0.002")], "controller.control_period", "control_thread.period_us"),
        (&[Set("controller.drive.wheel_radius", "0.2")], "controller.drive", "drives.wheel_radius_m"),
        (&[Set("controller.estimator.cutoff", "2000.0")], "controller.estimator.cutoff", "Nyquist"),
        // The controller's own feet timeout against the laser's scan period.
        (&[Set("controller.estimator.feet_timeout", "0.1")], "controller.estimator.feet_timeout", "1.5 scan periods of the URG-04LX"),
        // The tracker's own validation.
        (&[Set("feet.leg_min_points", "2")], "feet.leg_min_points", "too few"),
        (&[Set("feet.laser.x_m", "0.0")], "feet.laser", "laser.mount"),
        // The tracker's region against the band: a user held at d_min stays in it.
        (&[Set("feet.region_of_interest.x_max_m", "-0.1")], "feet.region_of_interest.x_max_m", "at least -0.050 m"),
        (&[Set("controller.distance.d_min", "0.05")], "feet.region_of_interest.x_max_m", "controller.distance.d_min = 0.05 m"),
        // The quick stop's bound, which sets the drives' 0x6085.
        (&[Set("drives.quick_stop_mps2", "0.0")], "drives.quick_stop_mps2", "(0, 20] m/s^2"),
        (&[Set("drives.left.quick_stop_deceleration", "100000")], "drives.left.quick_stop_deceleration", "keep one of them"),
        (&[Set("drives.quick_stop_tracking_margin", "0.5")], "drives.quick_stop_tracking_margin", "0..0.5"),
        // The asynchronous side's runtime.
        (&[Set("async_runtime.priority", "80")], "async_runtime.priority", "not below control_thread.priority (80)"),
        (&[Set("async_runtime.priority", "-1")], "async_runtime.priority", "nor 0 (SCHED_OTHER)"),
        (&[Set("async_runtime.worker_threads", "0")], "async_runtime.worker_threads", "1..=64"),
        (&[Set("async_runtime.policy", "\"fifo\"")], "async_runtime.policy", "unknown key"),
        // Laser.
        (&[Set("laser.model", "\"lms\"")], "laser.model", "unknown variant"),
        (&[Set("laser.steps", "[0, 725]")], "laser.steps", "URG-04LX"),
        (&[Set("laser.cluster", "0")], "laser.cluster", "1..=99"),
        (&[Remove("laser.mount")], "laser.mount", "required"),
        (&[Set("laser.mount.yaw_rad", "nan")], "laser.mount.yaw_rad", "finite"),
        (&[Set("laser.device", "\"\"")], "laser.device", "empty"),
        // Safety limits.
        (&[Set("safety.hands_off_n", "20.0")], "safety.hands_off_n", "below safety.hands_on_n"),
        (&[Set("safety.stop_timeout_ms", "100")], "safety.stop_timeout_ms", "controller.limits.stop_deceleration"),
        (&[Set("safety.laser_stale_ms", "150")], "safety.laser_stale_ms", "two scan periods"),
        (&[Set("safety.arm_hold_ms", "0")], "safety.arm_hold_ms", "deliberate"),
        (&[Set("safety.jr3_max_counter_gaps", "100")], "safety.jr3_max_counter_gaps", "1..=64"),
        (&[Set("safety.max_consecutive_overruns", "0")], "safety.max_consecutive_overruns", "at least 1"),
        (&[Set("safety.after_stop", "\"coast\"")], "safety.after_stop", "unknown variant"),
        // Diagnostics and the status socket.
        (&[Set("diagnostics.log_format", "\"xml\"")], "diagnostics.log_format", "unknown variant"),
        (&[Set("diagnostics.summary_interval_ms", "10")], "diagnostics.summary_interval_ms", "too short"),
        (&[Set("status.path", LONG_PATH)], "status.path", "107 bytes"),
        (&[Set("status.group", "\"bad group!\"")], "status.group", "not a group name"),
        (&[Set("status.control_group", "\"9lives\"")], "status.control_group", "not a group name"),
        // The flight recorder.
        (&[Set("recorder.seconds", "0")], "recorder.seconds", "1..=600"),
        (&[Set("recorder.directory", "\"\"")], "recorder.directory", "is empty"),
        (&[Set("recorder.snapshot_interval_ms", "60000")], "recorder.snapshot_interval_ms", "recorder.seconds"),
        (&[Set("recorder.post_trigger_ms", "60000")], "recorder.post_trigger_ms", "more than 10000"),
        (&[Set("recorder.colour", "1")], "recorder.colour", "unknown key"),
    ];
    for (edits, key, reason) in cases {
        let text = edited(edits);
        match RobotConfig::parse(&text, "bad.toml") {
            Ok(_) => panic!("accepted a file that should fail at {key}"),
            Err(e) => {
                assert_eq!(e.key(), Some(key), "wrong key for {key}: {e}");
                let message = e.to_string();
                assert!(
                    message.starts_with("bad.toml") && message.contains(key),
                    "{message}"
                );
                assert!(
                    message.contains(reason),
                    "{key}: {reason:?} not in {message}"
                );
            }
        }
    }
}

#[test]
fn parse_errors_say_where() {
    let text = example_text().replace("sign = 1 ", "sing = 1 ");
    let e = RobotConfig::parse(&text, "rollator.toml").unwrap_err();
    let line = text.lines().position(|l| l.starts_with("sing")).unwrap() + 1;
    assert_eq!(e.key(), Some("drives.left.sing"));
    assert!(
        e.to_string().starts_with(&format!(
            "rollator.toml:{line}: drives.left.sing: unknown key"
        )),
        "{e}"
    );
    // The serde error is kept as the source.
    assert!(std::error::Error::source(&e).is_some());

    // Keys that are not bare TOML keys are named as TOML quotes them (found by the
    // robot_config fuzz target: an empty key was refused naming no key at all).
    for (line, named) in [
        ("'' = 3", "\"\""),
        ("'a b' = 3", "\"a b\""),
        ("[drives.left]\n'x.y' = 3", "drives.left.\"x.y\""),
    ] {
        let table = line.lines().next().filter(|l| l.starts_with('['));
        let text = match table {
            Some(header) => example_text().replace(&format!("{header}\n"), &format!("{line}\n")),
            None => format!("{line}\n{}", example_text()),
        };
        let e = RobotConfig::parse(&text, "rollator.toml").unwrap_err();
        assert_eq!(e.key(), Some(named), "{e}");
        assert!(
            e.to_string().contains(&format!(": {named}: unknown key")),
            "{e}"
        );
    }

    let e = RobotConfig::parse("[drives\nnode = 1\n", "broken.toml").unwrap_err();
    match e {
        ConfigError::Syntax { line, .. } => assert_eq!(line, 1),
        other => panic!("{other}"),
    }

    let e = RobotConfig::load("/nonexistent/rollator.toml".as_ref()).unwrap_err();
    assert!(matches!(e, ConfigError::Read { .. }), "{e}");
}

#[test]
fn a_budget_refusal_keeps_the_canopen_error() {
    let text = edited(&[Edit::Set("control_thread.period_us", "700")]);
    let e = RobotConfig::parse(&text, "bad.toml").unwrap_err();
    let source = std::error::Error::source(&e).unwrap();
    assert!(
        source
            .downcast_ref::<rollator_canopen::BusConfigError>()
            .is_some(),
        "{source}"
    );
}

#[test]
fn one_bus_for_everything_is_checked_as_one_schedule() {
    // Slow enough for both on one bus: 2 ms.
    let text = edited(&[
        Edit::Set("buses.sensors.interface", "\"can-drives\""),
        Edit::Set("control_thread.period_us", "2000"),
        Edit::Set("drives.left.feedback_timeout_ms", "40"),
        Edit::Set("drives.right.feedback_timeout_ms", "40"),
        Edit::Set("safety.control_stale_ms", "40"),
        Edit::Set("safety.jr3_stale_ms", "40"),
    ]);
    let summary = RobotConfig::parse(&text, "one-bus.toml")
        .unwrap()
        .validate()
        .unwrap();
    assert!(summary.shared_bus);
    assert_eq!(summary.drive_bus_load, summary.sensor_bus_load);
    // Drives (SYNC, PDOs, heartbeats) plus four JR3 frames per 2 ms.
    assert!(summary.drive_bus_load > 0.5 && summary.drive_bus_load < 0.7);
    // At 1 kHz the same is too much for one bus.
    let text = edited(&[Edit::Set("buses.sensors.interface", "\"can-drives\"")]);
    let e = RobotConfig::parse(&text, "one-bus.toml").unwrap_err();
    assert_eq!(e.key(), Some("buses.drives.max_load"), "{e}");
}
