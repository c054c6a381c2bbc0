//! The CANopen master and the emulated CiA 402 drives on real SocketCAN (vcan), and the
//! emulator's SDO server on the wire with can-utils (`cansend`, `candump`).
//!
//! Every test needs root and a kernel with vcan; `tests/vcan/run` runs them (in a VM where the
//! host kernel has no CAN). The can-utils test needs `cansend` and `candump` on the PATH.
//! Inside the VM code runs ~20x slower, so timing here is generous: these tests check function;
//! timing is checked on virtual time in `canopen_bus.rs` and `drivers/canopen/tests`.
//!
//! The external-cycle test runs the robot's arrangement: the master's bus task on one raw
//! socket, and a plain thread on fixed deadlines sending SYNC and the RPDOs through a
//! second, non-blocking socket (`SocketCan::open_sender`). The counting allocator installed
//! here proves that thread's cycle allocation-free on the real socket.

use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rollator_can::bus_event::class;
use rollator_can::{CanFilter, CanFrame, CanTransport, EndpointOptions, SocketCan};
use rollator_canopen::cia402::{self, DriveState};
use rollator_canopen::{
    BusConfig, BusHandle, BusStatus, CycleSource, CyclicWriter, DriveConfig, DrivePhase,
    DriveWatchdog, ExternalCycle, Goal, InitiateData, Message, NmtState, NodeId, SdoClientConfig,
    SdoResponse, SyncWriter, WriterState,
};
use rollator_drive_emulator::{DriveEmulator, DriveParams};
use rollator_test_support::{CountingAllocator, count_allocations};
use rollator_tests::vcan::VcanInterface;
use tokio::time::timeout;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// The tests that run a master and two emulated drives take turns: two such systems at once in
/// the VM (debug builds, software emulation) starve each other's heartbeats on a loaded host.
static ONE_SYSTEM_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

const PATIENCE: Duration = Duration::from_secs(60);

fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

fn open(name: &str, options: &EndpointOptions) -> SocketCan {
    SocketCan::open_with(name, options).unwrap_or_else(|e| panic!("{e}"))
}

/// A drive configured for a slow machine: 10 ms cycle, watchdogs and timeouts in seconds.
fn slow_drive(name: &str, n: u8) -> DriveConfig {
    let mut d = DriveConfig::new(name, node(n));
    d.heartbeat_period = Duration::from_millis(100);
    d.heartbeat_timeout = Duration::from_secs(3);
    d.watchdog = DriveWatchdog::Required {
        timeout: Duration::from_secs(3),
    };
    d.enable_timeout = Duration::from_secs(30);
    d.command_timeout = Duration::from_secs(2);
    d.feedback_timeout = Duration::from_secs(1);
    d.boot_timeout = Duration::from_secs(30);
    d.sdo = SdoClientConfig {
        timeout: Duration::from_secs(2),
        retries: 3,
    };
    d
}

async fn wait(master: &BusHandle, what: &str, f: impl FnMut(&BusStatus) -> bool) -> BusStatus {
    match timeout(PATIENCE, master.wait_for(f)).await {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => panic!("bus stopped while waiting for {what}: {e}"),
        Err(_) => panic!("timed out waiting for {what}: {:#?}", master.status()),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs SocketCAN vcan: run by tests/vcan/run"]
async fn master_and_two_emulated_drives_on_vcan() {
    let _turn = ONE_SYSTEM_AT_A_TIME.lock().await;
    let vcan = VcanInterface::create("canopen").unwrap_or_else(|e| panic!("{e}"));
    let name = vcan.name().to_string();
    let drives = vec![slow_drive("left", 1), slow_drive("right", 2).mirrored()];
    let mut emulators = Vec::new();
    for d in &drives {
        let (handle, _task) = DriveEmulator::new(d.node, DriveParams::default())
            .unwrap()
            .spawn(open(&name, &EndpointOptions::default()));
        emulators.push(handle);
    }
    let mut config = BusConfig::new(drives);
    config.sync_period = Duration::from_millis(10);
    config.master_heartbeat_period = Duration::from_millis(100);
    let master_socket = open(
        &name,
        &EndpointOptions {
            error_mask: class::ALL,
            ..Default::default()
        },
    );
    let (master, task) = rollator_canopen::spawn(master_socket, config).unwrap();
    let (left, right) = (
        master.drive("left").unwrap(),
        master.drive("right").unwrap(),
    );
    wait(&master, "both drives configured and operational", |s| {
        s.drives
            .iter()
            .all(|d| d.phase == DrivePhase::Running && d.nmt == Some(NmtState::Operational))
    })
    .await;
    // Read back one configured object over SDO on the real socket.
    let mode = master
        .sdo_upload(right, cia402::MODES_OF_OPERATION)
        .await
        .unwrap();
    assert_eq!(mode, [9]);
    master.enable_all().unwrap();
    wait(&master, "both drives operation enabled", |s| {
        s.drives
            .iter()
            .all(|d| d.state == Some(DriveState::OperationEnabled))
    })
    .await;
    // Command 1 rad/s until both wheels report it.
    let reached = timeout(PATIENCE, async {
        loop {
            master.set_velocities(&[1.0, 1.0]).unwrap();
            let ok = [left, right].into_iter().all(|id| {
                master
                    .feedback(id)
                    .is_some_and(|f| (f.wheel_velocity - 1.0).abs() < 0.1)
            });
            if ok {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
    assert!(
        reached.is_ok(),
        "wheels did not reach 1 rad/s: {:?} {:?}\n{:#?}",
        master.feedback(left),
        master.feedback(right),
        master.status()
    );
    assert!(emulators[0].physical().velocity > 0 && emulators[1].physical().velocity < 0);
    master.shutdown().unwrap();
    let ended = timeout(PATIENCE, task)
        .await
        .expect("bus task ends after shutdown");
    ended.unwrap().unwrap();
    // The drives act on the last frames when their own tasks have read them off the socket.
    let disabled = timeout(PATIENCE, async {
        while emulators
            .iter()
            .any(|e| e.power_state() == DriveState::OperationEnabled)
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
    assert!(
        disabled.is_ok(),
        "drives still enabled after the shutdown: {:?} {:?}",
        emulators[0].power_state(),
        emulators[1].power_state()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs SocketCAN vcan: run by tests/vcan/run"]
async fn statusword_upload_with_cansend_is_answered_on_the_wire() {
    let vcan = VcanInterface::create("cosdo").unwrap_or_else(|e| panic!("{e}"));
    let name = vcan.name().to_string();
    let (drive, _task) = DriveEmulator::new(node(1), DriveParams::default())
        .unwrap()
        .spawn(open(&name, &EndpointOptions::default()));
    // Our own receiver for the answer, and candump as an independent witness.
    let mut receiver = open(
        &name,
        &EndpointOptions {
            filters: vec![CanFilter::standard_exact(0x581)],
            ..Default::default()
        },
    );
    let candump = Command::new("candump")
        .args(["-L", "-n", "1", "-T", "60000", &format!("{name},581:7FF")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("candump (can-utils) on the PATH");
    // Let the emulator boot and candump bind before asking.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let status = Command::new("cansend")
        .args([name.as_str(), "601#4041600000000000"])
        .status()
        .expect("cansend (can-utils) on the PATH");
    assert!(status.success(), "cansend failed: {status}");

    let answer = timeout(PATIENCE, receiver.recv())
        .await
        .expect("an SDO answer within the patience")
        .unwrap();
    let Message::SdoResponse {
        node: from,
        response,
    } = Message::decode(&answer.frame).unwrap()
    else {
        panic!("not an SDO response: {:?}", answer.frame)
    };
    assert_eq!(from, node(1));
    let SdoResponse::InitiateUpload {
        address,
        data: InitiateData::Expedited(data),
    } = response
    else {
        panic!("not an expedited upload answer: {response:?}")
    };
    assert_eq!(address, cia402::STATUSWORD);
    let statusword = u16::from_le_bytes([data.as_slice()[0], data.as_slice()[1]]);
    assert_eq!(statusword, drive.statusword());
    assert_eq!(
        cia402::Statusword(statusword).state(),
        Some(DriveState::SwitchOnDisabled),
        "a freshly booted drive"
    );

    let out = tokio::task::spawn_blocking(move || candump.wait_with_output())
        .await
        .unwrap()
        .unwrap();
    let line = String::from_utf8_lossy(&out.stdout);
    // `(1700000000.000000) vcanXX 581#4B41600040020000`
    let frame = line.split_whitespace().nth(2).unwrap_or_else(|| {
        panic!(
            "candump printed {line:?}, stderr {:?}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    let expected = format!(
        "581#4B416000{:02X}{:02X}0000",
        statusword & 0xFF,
        statusword >> 8
    );
    assert_eq!(frame, expected);
}

/// The control thread's stand-in: a plain thread on deadlines `period` apart,
/// writing the cycle with `targets` until told to stop. Returns the writer and the heap calls
/// its cycles made.
fn control_thread(
    mut writer: CyclicWriter<rollator_can::SocketCanSender>,
    period: Duration,
    targets: Arc<std::sync::Mutex<f64>>,
    running: Arc<AtomicBool>,
) -> std::thread::JoinHandle<(CyclicWriter<rollator_can::SocketCanSender>, usize)> {
    let (left, right) = (
        writer.drive("left").unwrap(),
        writer.drive("right").unwrap(),
    );
    std::thread::spawn(move || {
        let mut next = Instant::now();
        let mut allocations = 0;
        while running.load(Ordering::Acquire) {
            // The lock is the test's way of handing targets in; only the writer is counted.
            let target = *targets.lock().unwrap();
            allocations += count_allocations(|| {
                writer.set_target(left, target).unwrap();
                writer.set_target(right, target).unwrap();
                writer.write_cycle()
            });
            next += period;
            let now = Instant::now();
            while next <= now {
                next += period;
            }
            std::thread::sleep(next - now);
        }
        (writer, allocations)
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs SocketCAN vcan: run by tests/vcan/run"]
async fn external_cycle_on_a_second_non_blocking_socket_drives_two_emulated_drives() {
    let _turn = ONE_SYSTEM_AT_A_TIME.lock().await;
    let vcan = VcanInterface::create("coext").unwrap_or_else(|e| panic!("{e}"));
    let name = vcan.name().to_string();
    let drives = vec![slow_drive("left", 1), slow_drive("right", 2).mirrored()];
    let mut emulators = Vec::new();
    for d in &drives {
        let (handle, _task) = DriveEmulator::new(d.node, DriveParams::default())
            .unwrap()
            .spawn(open(&name, &EndpointOptions::default()));
        emulators.push(handle);
    }
    let period = Duration::from_millis(10);
    let mut config = BusConfig::new(drives);
    config.sync_period = period;
    config.master_heartbeat_period = Duration::from_millis(100);
    config.cycle = CycleSource::External(ExternalCycle {
        writer_timeout: Duration::from_secs(2),
        supervision_timeout: Duration::from_secs(2),
        ..ExternalCycle::default()
    });
    let master_socket = open(
        &name,
        &EndpointOptions {
            error_mask: class::ALL,
            ..Default::default()
        },
    );
    let (master, task) = rollator_canopen::spawn(master_socket, config).unwrap();
    let (left, right) = (
        master.drive("left").unwrap(),
        master.drive("right").unwrap(),
    );
    let writer = master
        .cyclic_writer(SocketCan::open_sender(&name).unwrap_or_else(|e| panic!("{e}")))
        .unwrap();
    let targets = Arc::new(std::sync::Mutex::new(1.0));
    let running = Arc::new(AtomicBool::new(true));
    let thread = control_thread(writer, period, targets.clone(), running.clone());
    wait(&master, "both drives configured and operational", |s| {
        s.drives
            .iter()
            .all(|d| d.phase == DrivePhase::Running && d.nmt == Some(NmtState::Operational))
    })
    .await;
    // Commanded from the start, but nothing moves before the drives are enabled.
    assert!(emulators.iter().all(|e| e.physical().wheel_speed == 0.0));
    master.enable_all().unwrap();
    wait(&master, "both drives operation enabled", |s| {
        s.drives
            .iter()
            .all(|d| d.state == Some(DriveState::OperationEnabled))
    })
    .await;
    let reached = timeout(PATIENCE, async {
        loop {
            let ok = [left, right].into_iter().all(|id| {
                master
                    .feedback(id)
                    .is_some_and(|f| (f.wheel_velocity - 1.0).abs() < 0.1)
            });
            if ok {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
    assert!(
        reached.is_ok(),
        "wheels did not reach 1 rad/s: {:?} {:?}\n{:#?}",
        master.feedback(left),
        master.feedback(right),
        master.status()
    );
    assert!(emulators[0].physical().velocity > 0 && emulators[1].physical().velocity < 0);
    assert_eq!(
        master.status().bus.cyclic_writer,
        Some(WriterState::Running)
    );
    // The control thread hangs: the master quick-stops the drives over SDO.
    running.store(false, Ordering::Release);
    let (writer, allocations) = tokio::task::spawn_blocking(move || thread.join().unwrap())
        .await
        .unwrap();
    assert_eq!(allocations, 0, "heap calls in the control thread's cycles");
    let stats = writer.counters().snapshot();
    assert!(stats.cycles > 10, "{stats:?}");
    assert_eq!(stats.sync_failures + stats.rpdo_failures, 0, "{stats:?}");
    let s = wait(&master, "writer stalled", |s| {
        s.bus.cyclic_writer == Some(WriterState::Stalled)
    })
    .await;
    assert!(s.drives.iter().all(|d| d.goal == Goal::QuickStop));
    // Without SYNC no TPDO reports it: look at the drives themselves.
    let stopped = timeout(PATIENCE, async {
        while emulators.iter().any(|e| {
            e.power_state() != DriveState::QuickStopActive || e.physical().wheel_speed.abs() > 0.05
        }) {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    assert!(
        stopped.is_ok(),
        "drives not quick-stopped: {:?} {:?}",
        emulators[0].power_state(),
        emulators[1].physical()
    );
    master.shutdown().unwrap();
    timeout(PATIENCE, task)
        .await
        .expect("bus task ends after shutdown")
        .unwrap()
        .unwrap();
}

#[tokio::test]
#[ignore = "needs SocketCAN vcan: run by tests/vcan/run"]
async fn the_sync_writer_on_a_socket_feeds_a_sensor_bus_without_allocating() {
    let vcan = VcanInterface::create("cosync").unwrap_or_else(|e| panic!("{e}"));
    let name = vcan.name().to_string();
    let mut sensors = open(
        &name,
        &EndpointOptions {
            filters: vec![CanFilter::standard_exact(0x080)],
            ..Default::default()
        },
    );
    let mut sync = SyncWriter::new(
        SocketCan::open_sender(&name).unwrap_or_else(|e| panic!("{e}")),
        None,
    );
    let allocations = count_allocations(|| {
        for _ in 0..5 {
            sync.write_sync().unwrap();
        }
    });
    assert_eq!(allocations, 0, "heap calls in 5 SYNCs on a raw socket");
    for _ in 0..5 {
        let got = timeout(PATIENCE, sensors.recv()).await.unwrap().unwrap();
        assert_eq!(got.frame, CanFrame::data_std(0x080, &[]));
    }
    assert_eq!(sync.counters().snapshot().frames_sent, 5);
}
