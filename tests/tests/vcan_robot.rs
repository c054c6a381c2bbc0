//! The robot program on real SocketCAN: a vcan interface for the drives, one for the sensors,
//! a pty for the laser, the emulators in this test process on their own sockets. First the
//! program in process (`rollator_robot::start` with the hardware platform): start, arm, move,
//! stop, `rollator status` over its socket; then the real `rollator run` binary as a child
//! process: SIGTERM gives exit 0 with the drives NMT-stopped, and a SIGKILLed program's drives
//! stop by their own watchdog.
//!
//! Inside the VM code runs ~20x slower: the configuration uses a 10 ms control period and
//! timeouts in seconds; these tests check function, not timing.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use rollator_can::SocketCan;
use rollator_canopen::NodeId;
use rollator_canopen::cia402::DriveState;
use rollator_drive_emulator::{DriveEmulator, DriveHandle, DriveParams};
use rollator_jr3::Wrench;
use rollator_jr3_emulator::{EmulatorConfig as Jr3EmulatorConfig, Jr3Emulator, Jr3EmulatorHandle};
use rollator_laser_emulator::render::{LaserMount, Scene};
use rollator_laser_emulator::{EmulatorConfig as LaserConfig, LaserEmulator, SensorModel};
use rollator_robot::{Platform, RobotConfig, SafetyState, StatusDocument, read_status};
use rollator_tests::vcan::VcanInterface;

const PATIENCE: Duration = Duration::from_secs(120);

/// The two tests take turns: two whole programs with their emulators at once starve each other
/// in the VM (software emulation, debug builds).
static ONE_PROGRAM_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The two emulated buses' devices and the laser on a pty.
struct Devices {
    drive_bus: VcanInterface,
    sensor_bus: VcanInterface,
    drives: Vec<DriveHandle>,
    jr3: Vec<Jr3EmulatorHandle>,
    _laser: LaserEmulator,
    dir: PathBuf,
}

fn socket(interface: &str) -> SocketCan {
    SocketCan::open(interface).unwrap_or_else(|e| panic!("{e}"))
}

impl Devices {
    fn start(tag: &str) -> Devices {
        let drive_bus = VcanInterface::create(&format!("{tag}d")).unwrap_or_else(|e| panic!("{e}"));
        let sensor_bus =
            VcanInterface::create(&format!("{tag}s")).unwrap_or_else(|e| panic!("{e}"));
        let dir =
            std::env::temp_dir().join(format!("rollator-vcan-robot-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let drives = [1u8, 2]
            .into_iter()
            .map(|n| {
                // A 10 ms housekeeping tick (as the control period): four emulators and the
                // program share the VM's two slow CPUs.
                let params = DriveParams {
                    tick: Duration::from_millis(10),
                    ..DriveParams::default()
                };
                DriveEmulator::new(NodeId::new(n).unwrap(), params)
                    .unwrap()
                    .spawn(socket(drive_bus.name()))
                    .0
            })
            .collect();
        let jr3 = [11u8, 12]
            .into_iter()
            .map(|n| {
                let (emulator, handle) = Jr3Emulator::new(
                    socket(sensor_bus.name()),
                    Jr3EmulatorConfig::new(rollator_jr3::NodeId::new(n).unwrap()),
                );
                tokio::spawn(emulator.run());
                handle
            })
            .collect();
        let mut laser_config = LaserConfig::new(
            SensorModel::urg_04lx(),
            Scene::new().with_leg(-0.5, 0.1).with_leg(-0.5, -0.1),
        );
        laser_config.mount = LaserMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: std::f64::consts::PI,
        };
        let laser = LaserEmulator::start(laser_config, dir.join("laser")).unwrap();
        Devices {
            drive_bus,
            sensor_bus,
            drives,
            jr3,
            _laser: laser,
            dir,
        }
    }

    /// The example configuration on these devices, slowed down for the VM.
    fn config(&self) -> RobotConfig {
        let mut c = slowed(RobotConfig::example());
        c.buses.drives.interface = self.drive_bus.name().into();
        c.buses.sensors.interface = self.sensor_bus.name().into();
        c.laser.device = self.dir.join("laser");
        c.status.path = self.dir.join("status.sock");
        c
    }

    fn grip(&self, push_n: f64) {
        let half = push_n / 2.0;
        self.jr3[0].set_true_wrench(Wrench {
            fx: half,
            fz: 30.0,
            ..Wrench::default()
        });
        self.jr3[1].set_true_wrench(Wrench {
            fx: half,
            fz: -30.0,
            ..Wrench::default()
        });
    }

    fn release(&self) {
        for j in &self.jr3 {
            j.set_true_wrench(Wrench::default());
        }
    }

    fn rolling(&self, threshold: f64) -> bool {
        self.drives
            .iter()
            .any(|d| d.physical().wheel_speed.abs() > threshold)
    }

    async fn wait_until(&self, what: &str, mut condition: impl FnMut(&Devices) -> bool) {
        let deadline = tokio::time::Instant::now() + PATIENCE;
        while !condition(self) {
            assert!(
                tokio::time::Instant::now() < deadline,
                "timed out waiting for {what}: wheels {:?}, states {:?}",
                self.drives
                    .iter()
                    .map(|d| d.physical().wheel_speed)
                    .collect::<Vec<_>>(),
                self.drives
                    .iter()
                    .map(|d| d.power_state())
                    .collect::<Vec<_>>()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

impl Drop for Devices {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

async fn status_until(
    path: &Path,
    what: &str,
    mut condition: impl FnMut(&StatusDocument) -> bool,
) -> StatusDocument {
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let mut last;
    loop {
        match read_status(path, Duration::from_secs(5)).await {
            Ok(doc) if condition(&doc) => return doc,
            Ok(doc) => last = Some(format!("{:?}", doc.safety)),
            Err(e) => last = Some(e.to_string()),
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "timed out waiting for {what}; last: {last:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// A 10 ms control period and timeouts in seconds: the VM runs code ~20x slower.
fn slowed(mut c: RobotConfig) -> RobotConfig {
    c.recorder.directory = std::env::temp_dir().join("rollator-vcan-recordings");
    c.control_thread.period_us = 10_000;
    c.control_thread.allow_non_realtime = true;
    // mlockall of a debug build read over 9p into the VM's small memory costs more than it
    // buys here: these tests check function, not timing.
    c.control_thread.lock_memory = false;
    for d in [&mut c.drives.left, &mut c.drives.right] {
        d.heartbeat_period_ms = 100;
        d.heartbeat_timeout_ms = 10_000;
        d.watchdog_timeout_ms = 1000;
        d.boot_timeout_ms = 30_000;
        d.enable_timeout_ms = 30_000;
        d.command_timeout_ms = 2000;
        d.feedback_timeout_ms = 5000;
        d.sdo_timeout_ms = 2000;
    }
    c.drives.master_heartbeat_ms = 100;
    c.jr3.ack_timeout_ms = 5000;
    let s = &mut c.safety;
    s.arm_hold_ms = 500;
    s.jr3_stale_ms = 3000;
    s.jr3_max_counter_gaps = 64;
    s.laser_stale_ms = 3000;
    s.feet_stale_ms = 3000;
    s.control_stale_ms = 2000;
    s.stop_timeout_ms = 3000;
    s.max_consecutive_overruns = 100;
    c.controller.estimator.feet_timeout = 2.0;
    c.controller.max_time_step = 0.5;
    c.diagnostics.summary_interval_ms = 2000;
    c
}

#[test]
fn the_vm_configuration_is_valid() {
    // The configuration of the vcan tests, checked on any machine (no vcan needed), so that a
    // change of the limits shows here first.
    let c = slowed(RobotConfig::example());
    c.validate()
        .unwrap_or_else(|e| panic!("{}", rollator_robot::error_chain(&e)));
    // `rollator run` reads it from the file the test writes.
    let text = c.to_toml();
    let parsed = RobotConfig::parse(&text, "vm.toml").unwrap();
    assert_eq!(parsed.control_period(), Duration::from_millis(10));
    assert_eq!((parsed.safety, parsed.drives), (c.safety, c.drives));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs SocketCAN vcan: run by tests/vcan/run"]
async fn the_program_on_vcan_starts_arms_moves_and_stops() {
    let _turn = ONE_PROGRAM_AT_A_TIME.lock().await;
    let _ = tracing_subscriber::fmt()
        .with_test_writer()
        .with_env_filter("info")
        .try_init();
    let devices = Devices::start("rin");
    let config = devices.config();
    let status_path = config.status.path.clone();
    let robot = rollator_robot::start(config, Platform::hardware())
        .await
        .unwrap_or_else(|e| panic!("start-up: {}", rollator_robot::error_chain(&e)));
    // `rollator status` reads this socket.
    status_until(&status_path, "disarmed", |d| {
        d.safety.state == SafetyState::Disarmed
    })
    .await;
    assert!(!devices.rolling(0.01), "rolled before arming");
    devices.grip(0.0);
    status_until(&status_path, "armed", |d| {
        d.safety.state == SafetyState::Armed
    })
    .await;
    devices.grip(40.0);
    devices
        .wait_until("the wheels rolling forward", |d| d.rolling(0.3))
        .await;
    devices.release();
    status_until(&status_path, "stopped", |d| {
        d.safety.state == SafetyState::Stopped
    })
    .await;
    devices.wait_until("standstill", |d| !d.rolling(0.05)).await;
    let report = tokio::time::timeout(PATIENCE, robot.shutdown())
        .await
        .expect("shutdown in time")
        .expect("clean shutdown");
    assert!(
        report.master_stopped && report.nmt_stopped && report.drives_disabled,
        "{report:?}"
    );
    devices
        .wait_until("both drives NMT stopped", |d| {
            d.drives
                .iter()
                .all(|d| d.nmt_state() == rollator_canopen::NmtState::Stopped)
        })
        .await;
}

fn rollator_binary() -> PathBuf {
    // target/<profile>/deps/vcan_robot-HASH -> target/<profile>/rollator (built with the
    // workspace's test binaries: the rollator package's own tests need it).
    let exe = std::env::current_exe().unwrap();
    let binary = exe.parent().unwrap().parent().unwrap().join("rollator");
    assert!(
        binary.exists(),
        "{} not built (cargo build -p rollator)",
        binary.display()
    );
    binary
}

/// The `rollator run` child; killed when the test ends early, its log printed then.
struct Program {
    child: Child,
    log: PathBuf,
}

impl Drop for Program {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if std::thread::panicking() {
            let log = std::fs::read_to_string(&self.log).unwrap_or_default();
            eprintln!("--- rollator run's log ---\n{log}");
        }
    }
}

fn spawn_program(devices: &Devices, config: &RobotConfig, run: &str) -> Program {
    let path = devices.dir.join("rollator.toml");
    std::fs::write(&path, config.to_toml()).unwrap();
    let log = devices.dir.join(format!("rollator-{run}.log"));
    let child = Command::new(rollator_binary())
        .args(["run", "--log-format", "json", "--config"])
        .arg(&path)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    Program { child, log }
}

async fn wait_exit(program: &mut Program) -> std::process::ExitStatus {
    let deadline = tokio::time::Instant::now() + PATIENCE;
    loop {
        if let Some(status) = program.child.try_wait().unwrap() {
            return status;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the program did not exit"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs SocketCAN vcan: run by tests/vcan/run"]
async fn rollator_run_exits_0_on_sigterm_and_a_killed_one_is_stopped_by_the_drives_watchdog() {
    let _turn = ONE_PROGRAM_AT_A_TIME.lock().await;
    let devices = Devices::start("rbin");
    let config = devices.config();
    let status_path = config.status.path.clone();

    // SIGTERM: controlled stop, drives off, NMT stop, exit 0.
    let mut program = spawn_program(&devices, &config, "sigterm");
    status_until(&status_path, "disarmed", |d| {
        d.safety.state == SafetyState::Disarmed
    })
    .await;
    // SAFETY: a signal to our own child.
    assert_eq!(
        unsafe { libc::kill(program.child.id() as i32, libc::SIGTERM) },
        0
    );
    let status = wait_exit(&mut program).await;
    assert_eq!(status.code(), Some(0), "exit status after SIGTERM");
    let log = std::fs::read_to_string(&program.log).unwrap();
    assert!(log.lines().all(|l| l.starts_with('{')), "JSON lines: {log}");
    assert!(log.contains("\"step\":\"drives\""), "{log}");
    devices
        .wait_until("both drives NMT stopped", |d| {
            d.drives
                .iter()
                .all(|d| d.nmt_state() == rollator_canopen::NmtState::Stopped)
        })
        .await;

    // SIGKILL while rolling: the drives stop by their own watchdog (the master's heartbeat is
    // gone; abort connection option: quick stop).
    let mut program = spawn_program(&devices, &config, "sigkill");
    status_until(&status_path, "disarmed", |d| {
        d.safety.state == SafetyState::Disarmed
    })
    .await;
    devices.release();
    tokio::time::sleep(Duration::from_millis(500)).await;
    devices.grip(0.0);
    status_until(&status_path, "armed", |d| {
        d.safety.state == SafetyState::Armed
    })
    .await;
    devices.grip(40.0);
    devices
        .wait_until("the wheels rolling forward", |d| d.rolling(0.3))
        .await;
    program.child.kill().unwrap();
    let _ = wait_exit(&mut program).await;
    devices
        .wait_until("standstill by the drives' watchdog", |d| !d.rolling(0.05))
        .await;
    devices
        .wait_until("both drives out of operation enabled", |d| {
            d.drives
                .iter()
                .all(|d| d.power_state() != DriveState::OperationEnabled)
        })
        .await;
}

/// A short scenario for `rollator sim` in the VM: the user stands and pushes for 4 s, the
/// feet seen at 10 Hz, the controller at the VM configuration's 10 ms period and patience.
const VM_SCENARIO: &str = r#"
name = "vm-push"
description = "Standing user pushes with 10 N for 4 s (rollator sim on vcan in the VM)."
duration_s = 4.0
seed = 1

[initial]
distance_m = 0.4

[robot]
wheel_time_constant_s = 0.03

[human]
behaviour = "standing"

[sensor]
rate_hz = 10.0
noise_std_m = 0.005
latency_s = 0.01

[[force]]
duration_s = 4.0
force_n = 10.0

[controller]
control_period = 0.01
max_time_step = 0.5

[controller.distance]
d_min = 0.1
d_max = 0.8

[controller.estimator]
feet_timeout = 2.0

[full_stack]
laser_model = "urg"
laser_rate_hz = 10
"#;

#[test]
fn the_vm_scenario_is_valid() {
    let scenario = rollator_sim::Scenario::parse(VM_SCENARIO, "vm-push.toml")
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(scenario.controller.control_period, 0.01);
}

/// Runs `rollator sim` on two fresh vcan interfaces (prefix `prefix`) with `scenario` (file
/// `name`.toml) under the modified policy; returns its standard output and `full-stack.json`'s
/// one run, after checking that it exited 0 and says where it ran.
async fn rollator_sim_on_vcan(prefix: &str, name: &str, scenario: &str) -> serde_json::Value {
    let _turn = ONE_PROGRAM_AT_A_TIME.lock().await;
    let drives = VcanInterface::create(&format!("{prefix}d")).unwrap_or_else(|e| panic!("{e}"));
    let sensors = VcanInterface::create(&format!("{prefix}s")).unwrap_or_else(|e| panic!("{e}"));
    let dir = std::env::temp_dir().join(format!("rollator-vcan-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario_path = dir.join(format!("{name}.toml"));
    std::fs::write(&scenario_path, scenario).unwrap();
    let config = dir.join("vm-robot.toml");
    std::fs::write(&config, slowed(RobotConfig::example()).to_toml()).unwrap();
    let out = dir.join("out");

    let output = tokio::task::spawn_blocking({
        let (drives, sensors) = (drives.name().to_string(), sensors.name().to_string());
        let (scenario, config, out) = (scenario_path.clone(), config.clone(), out.clone());
        move || {
            Command::new(rollator_binary())
                .arg("sim")
                .arg(&scenario)
                .args([
                    "--bus",
                    "vcan",
                    "--can-drives",
                    &drives,
                    "--can-sensors",
                    &sensors,
                ])
                .arg("--config")
                .arg(&config)
                .args(["--policy", "modified", "--no-plots", "--out"])
                .arg(&out)
                .stdin(Stdio::null())
                .output()
                .unwrap()
        }
    })
    .await
    .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "rollator sim on vcan: {}\n{stdout}\n{stderr}",
        output.status
    );
    assert!(
        stdout.contains(&format!("full stack on SocketCAN {}", drives.name())),
        "the table says where it ran: {stdout}"
    );
    assert!(out.join(format!("{name}-modified.csv")).exists());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("full-stack.json")).unwrap())
            .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let mut run = report[0].clone();
    run["stderr"] = serde_json::Value::String(stderr.into_owned());
    run
}

/// The safety states a full-stack run went through, with their times and latched faults.
fn safety_marks(run: &serde_json::Value) -> Vec<(f64, String, Option<String>)> {
    run["safety"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m["t_s"].as_f64().unwrap(),
                m["state"].as_str().unwrap().to_string(),
                m["fault"].as_str().map(str::to_string),
            )
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs SocketCAN vcan: run by tests/vcan/run"]
async fn rollator_sim_on_vcan_runs_a_scenario_through_real_sockets() {
    let run = rollator_sim_on_vcan("si", "vm-push", VM_SCENARIO).await;
    // The run's full-stack report: armed by the user's grip, cycles at the 10 ms period, the
    // robot never stopped by a fault.
    assert_eq!(run["policy"], "modified", "{run}");
    assert!(
        run["armed_after_s"].as_f64().is_some(),
        "never armed: {run}"
    );
    assert!(run["cycles"].as_u64().unwrap() >= 300, "{run}");
    let states: Vec<String> = safety_marks(&run).into_iter().map(|m| m.1).collect();
    assert!(states.iter().any(|s| s == "armed"), "{states:?}");
    assert!(
        !states.iter().any(|s| s == "fault"),
        "{states:?}\n{}",
        run["stderr"]
    );
}

/// A scenario's bus faults on vcan: an error frame sent by the run's own raw socket reaches the
/// program through the kernel, as a CAN controller driver's report would.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs SocketCAN vcan: run by tests/vcan/run"]
async fn rollator_sim_on_vcan_stops_the_robot_on_a_bus_off_error_frame() {
    let scenario = format!(
        "{}\n[[fault]]\ntime_s = 2.0\ndevice = \"drive_bus\"\nkind = \"bus_off\"\n",
        VM_SCENARIO.replace("name = \"vm-push\"", "name = \"vm-bus-off\"")
    );
    let run = rollator_sim_on_vcan("sb", "vm-bus-off", &scenario).await;
    let marks = safety_marks(&run);
    let armed = marks
        .iter()
        .position(|m| m.1 == "armed")
        .unwrap_or_else(|| panic!("never armed: {marks:?}\n{}", run["stderr"]));
    let (t_s, _, fault) = marks[armed..]
        .iter()
        .find(|m| m.1 == "fault")
        .unwrap_or_else(|| panic!("no fault after the bus-off: {marks:?}\n{}", run["stderr"]));
    assert_eq!(fault.as_deref(), Some("drive bus: bus-off"), "{marks:?}");
    // Not before the fault's time (the scenario's clock starts at arming).
    assert!(*t_s >= 2.0, "{marks:?}");
}
