//! Scenario files: the shipped ones load, bad ones are refused with the key and the problem.

use std::path::{Path, PathBuf};

use rollator_sim::{Scenario, ScenarioError};

fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
}

fn paper_text() -> String {
    std::fs::read_to_string(scenarios_dir().join("paper-fig4.toml")).unwrap()
}

fn error_of(text: &str) -> String {
    match Scenario::parse(text, "test.toml") {
        Ok(_) => panic!("scenario accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn every_shipped_scenario_loads_and_validates() {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(scenarios_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let scenario = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
            names.push(scenario.name);
        }
    }
    names.sort();
    assert_eq!(names, ["forward-fall", "paper-fig4", "walking"]);
}

#[test]
fn paper_scenario_holds_the_papers_numbers() {
    let s = Scenario::load(&scenarios_dir().join("paper-fig4.toml")).unwrap();
    assert_eq!(
        (s.controller.distance.d_min, s.controller.distance.d_max),
        (0.1, 0.8)
    );
    assert_eq!(s.initial.distance_m, 0.4);
    assert_eq!(s.controller.control_period, 0.001);
    assert_eq!(s.sensor.rate_hz, 120.0);
    let segments: Vec<(f64, f64)> = s.force.iter().map(|f| (f.duration_s, f.force_n)).collect();
    assert_eq!(segments, [(3.5, 10.0), (6.5, -10.0), (4.0, 10.0)]);
    assert_eq!(s.profile_at(3.49), (10.0, 0.0));
    assert_eq!(s.profile_at(3.5), (-10.0, 0.0));
    assert_eq!(s.profile_at(13.99), (10.0, 0.0));
    assert_eq!(s.profile_at(14.0), (0.0, 0.0));
}

#[test]
fn negative_sensor_rate_names_the_key_and_the_value() {
    let text = paper_text().replace("rate_hz = 120.0", "rate_hz = -5");
    let message = error_of(&text);
    assert!(
        message.contains("sensor.rate_hz: must be > 0, got -5"),
        "{message}"
    );
}

#[test]
fn all_value_problems_are_reported_together() {
    let text = paper_text()
        .replace("noise_std_m = 0.005", "noise_std_m = -0.1")
        .replace("duration_s = 6.5", "duration_s = 0.0");
    let Err(ScenarioError::Invalid { problems, .. }) = Scenario::parse(&text, "t") else {
        panic!("expected value problems");
    };
    let keys: Vec<&str> = problems.iter().map(|p| p.key.as_str()).collect();
    assert_eq!(keys, ["sensor.noise_std_m", "force[1].duration_s"]);
}

#[test]
fn unknown_key_is_refused_with_its_name_and_line() {
    let text = paper_text().replace("latency_s = 0.01", "latency_s = 0.01\nlatncy = 3");
    let message = error_of(&text);
    assert!(message.contains("unknown field `latncy`"), "{message}");
    assert!(message.contains("line "), "{message}");
    assert!(message.contains("test.toml"), "{message}");
}

#[test]
fn wrong_type_is_refused_with_the_offending_value_shown() {
    let text = paper_text().replace("distance_m = 0.4", "distance_m = \"far\"");
    let message = error_of(&text);
    assert!(message.contains("invalid type: string"), "{message}");
    assert!(message.contains("distance_m = \"far\""), "{message}");
}

#[test]
fn bad_controller_parameter_is_named_by_its_full_key() {
    let text = paper_text().replace("linear_mass = 20.0", "linear_mass = 500.0");
    let message = error_of(&text);
    assert!(
        message.contains("controller.admittance.linear_mass: must lie in 10..=30, got 500"),
        "{message}"
    );
}

#[test]
fn stumble_needs_its_time_and_force() {
    let text = std::fs::read_to_string(scenarios_dir().join("forward-fall.toml"))
        .unwrap()
        .replace("fall_force_n = 40.0\n", "");
    let message = error_of(&text);
    assert!(
        message.contains(
            "human.fall_force_n: required when human.behaviour = \"walking_then_stumble\""
        ),
        "{message}"
    );
}

#[test]
fn missing_file_is_named() {
    let err = Scenario::load(Path::new("/nonexistent/x.toml")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/x.toml"), "{err}");
}

#[test]
fn the_full_stack_table_is_optional_and_its_keys_are_checked_by_name() {
    // A file without the table (written before the full-stack simulator) still loads.
    let walking = Scenario::load(&scenarios_dir().join("walking.toml")).unwrap();
    assert_eq!(walking.full_stack, Default::default());
    let paper = Scenario::load(&scenarios_dir().join("paper-fig4.toml")).unwrap();
    assert_eq!(paper.full_stack.jr3_deadband_force_n, Some(0.0));
    assert_eq!(paper.full_stack.grip_ramp_s(), 0.3);

    let with = |table: &str| {
        format!(
            "{}\n[full_stack]\n{table}\n",
            strip_full_stack(&paper_text())
        )
    };
    let message = error_of(&with("laser_rate_hz = 0"));
    assert!(
        message.contains("full_stack.laser_rate_hz: must lie in 1..=1000 scans per second, got 0"),
        "{message}"
    );
    let message = error_of(&with("grip_force_n = -3.0"));
    assert!(
        message.contains("full_stack.grip_force_n: must be > 0, got -3"),
        "{message}"
    );
    let message = error_of(&with("laser = \"urg\""));
    assert!(message.contains("unknown field `laser`"), "{message}");
    let message = error_of(&with("laser_model = \"lms111\""));
    assert!(message.contains("lms111"), "{message}");

    let s = Scenario::parse(&with("config = \"robot.toml\"\nlaser_model = \"utm\""), "t").unwrap();
    assert_eq!(
        s.full_stack.config_path(Path::new("/srv/scenarios/a.toml")),
        Some(PathBuf::from("/srv/scenarios/robot.toml"))
    );
    assert_eq!(
        s.full_stack.laser_model,
        Some(rollator_sim::FullStackLaser::Utm)
    );
}

/// The scenario text without its `[full_stack]` table (the table is the file's last).
fn strip_full_stack(text: &str) -> String {
    match text.find("\n[full_stack]") {
        Some(at) => text[..at].to_owned(),
        None => text.to_owned(),
    }
}

#[test]
fn fault_entries_are_checked_by_key_and_kept_in_time_order() {
    let text = paper_text()
        + r#"
[[fault]]
time_s = 2.0
device = "laser"
kind = "stalled"

[[fault]]
time_s = 1.0
device = "drive.left"
kind = "emcy"
parameters = { code = 0x8130 }
"#;
    let scenario = Scenario::parse(&text, "test.toml").unwrap();
    let faults = scenario.faults();
    assert_eq!(faults.len(), 2);
    assert_eq!(faults[0].time_s, 1.0);
    assert_eq!(
        faults[0].kind,
        rollator_sim::FaultKind::DriveEmcy {
            side: rollator_sim::FaultSide::Left,
            code: 0x8130
        }
    );

    let bad = paper_text()
        + r#"
[[fault]]
time_s = 1.0
device = "laser"
kind = "stalled"

[[fault]]
time_s = 1.0
device = "user"
kind = "hands_off"

[[fault]]
time_s = 1.0
device = "drive.left"
kind = "foo"

[[fault]]
time_s = 99.0
device = "jr3.right"
kind = "silent"
"#;
    let error = error_of(&bad);
    assert!(
        error.contains(r#"fault[2].kind: "foo" is not a fault kind of drive.left (one of "emcy", "silent", "reboot", "heartbeat_lost")"#),
        "{error}"
    );
    assert!(
        error.contains("fault[3].time_s: must not be after the scenario's end"),
        "{error}"
    );
    // A key the entry does not have is named with its line by the parser.
    let typo = paper_text()
        + "\n[[fault]]\ntime_s = 1.0\ndevice = \"laser\"\nkind = \"stalled\"\nwhen = 3\n";
    assert!(error_of(&typo).contains("when"), "{}", error_of(&typo));
}

#[test]
fn every_fault_scenario_loads_with_one_fault() {
    let dir = scenarios_dir().join("faults");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let scenario = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(scenario.faults().len(), 1, "{}", path.display());
        count += 1;
    }
    assert_eq!(count, 24);
}
