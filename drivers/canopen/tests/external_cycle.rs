//! The external cycle: the master's bus task (boot, SDO, NMT, heartbeats, EMCY, feedback and
//! the CiA 402 state machine) and a control loop that sends SYNC and the RPDOs itself through
//! a `CyclicWriter` every millisecond, against two emulated drives on the bit-timed
//! `VirtualBus`, on tokio's paused clock. The control loop is a task here, as it is in the
//! simulator on virtual time; on the robot it is the real-time thread.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rollator_can::{
    CanFilter, CanFrame, EndpointOptions, ReceivedFrame, VirtualBus, VirtualSender,
};
use rollator_canopen::cia402::DriveState;
use rollator_canopen::{
    BusConfig, BusError, BusHandle, BusStatus, CycleSource, CyclicWriter, DriveConfig, DriveId,
    DrivePhase, EmcyCode, ExternalCycle, Goal, NmtState, NodeId, ObjectAddress, WriterState,
};
use rollator_drive_emulator::{DriveEmulator, DriveHandle, DriveParams};
use tokio::task::JoinHandle;
use tokio::time::{Instant, sleep, sleep_until, timeout};

const MS: Duration = Duration::from_millis(1);

fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

/// The control thread's stand-in: every millisecond, on absolute deadlines, the latest
/// targets go to the writer and one cycle is written.
struct ControlLoop {
    targets: Arc<Mutex<[f64; 2]>>,
    running: Arc<AtomicBool>,
    task: JoinHandle<CyclicWriter<VirtualSender>>,
}

impl ControlLoop {
    fn start(mut writer: CyclicWriter<VirtualSender>) -> Self {
        let targets = Arc::new(Mutex::new([0.0; 2]));
        let running = Arc::new(AtomicBool::new(true));
        let (left, right) = (
            writer.drive("left").unwrap(),
            writer.drive("right").unwrap(),
        );
        let task = tokio::spawn({
            let targets = targets.clone();
            let running = running.clone();
            async move {
                let mut next = Instant::now();
                while running.load(Ordering::Acquire) {
                    let [l, r] = *targets.lock().unwrap();
                    writer.set_target(left, l).unwrap();
                    writer.set_target(right, r).unwrap();
                    writer.write_cycle();
                    next += MS;
                    sleep_until(next).await;
                }
                writer
            }
        });
        ControlLoop {
            targets,
            running,
            task,
        }
    }

    fn command(&self, left: f64, right: f64) {
        *self.targets.lock().unwrap() = [left, right];
    }

    /// Stops calling the writer, as a hung control thread would.
    async fn stop(self) -> CyclicWriter<VirtualSender> {
        self.running.store(false, Ordering::Release);
        self.task.await.unwrap()
    }
}

struct Rig {
    bus: VirtualBus,
    master: BusHandle,
    master_task: JoinHandle<Result<(), BusError>>,
    drives: Vec<DriveHandle>,
    control: ControlLoop,
    left: DriveId,
    right: DriveId,
}

fn rig() -> Rig {
    rig_with(|_| {})
}

/// [`rig`] with the external cycle's settings changed by `tune`.
fn rig_with(tune: impl FnOnce(&mut ExternalCycle)) -> Rig {
    let bus = VirtualBus::with_bitrate(1_000_000);
    let mut config = BusConfig::new(vec![
        DriveConfig::new("left", node(1)),
        DriveConfig::new("right", node(2)).mirrored(),
    ])
    .external_cycle();
    if let CycleSource::External(external) = &mut config.cycle {
        tune(external);
    }
    let drives = config
        .drives
        .iter()
        .map(|d| {
            DriveEmulator::new(d.node, DriveParams::default())
                .unwrap()
                .spawn(bus.endpoint())
                .0
        })
        .collect();
    let (master, master_task) = rollator_canopen::spawn(bus.endpoint(), config).unwrap();
    let writer = master.cyclic_writer(bus.sender()).unwrap();
    let (left, right) = (
        master.drive("left").unwrap(),
        master.drive("right").unwrap(),
    );
    Rig {
        control: ControlLoop::start(writer),
        bus,
        master,
        master_task,
        drives,
        left,
        right,
    }
}

async fn wait(master: &BusHandle, what: &str, f: impl FnMut(&BusStatus) -> bool) -> BusStatus {
    match timeout(Duration::from_secs(10), master.wait_for(f)).await {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => panic!("bus stopped while waiting for {what}: {e}"),
        Err(_) => panic!("timed out waiting for {what}: {:#?}", master.status()),
    }
}

async fn running(master: &BusHandle) {
    wait(master, "both drives running", |s| {
        s.drives
            .iter()
            .all(|d| d.phase == DrivePhase::Running && d.nmt == Some(NmtState::Operational))
    })
    .await;
}

async fn enabled(master: &BusHandle) {
    wait(master, "both drives operation enabled", |s| {
        s.drives
            .iter()
            .all(|d| d.state == Some(DriveState::OperationEnabled))
    })
    .await;
}

/// The target velocity field of the RPDO1s a spy saw, per drive (0x201, 0x202).
fn rpdo_targets(frames: &[ReceivedFrame], cob_id: u32) -> Vec<i32> {
    frames
        .iter()
        .filter(|f| f.frame.id().map(|i| i.raw()) == Some(cob_id))
        .map(|f| {
            let d = f.frame.as_data().unwrap().data();
            i32::from_le_bytes([d[2], d[3], d[4], d[5]])
        })
        .collect()
}

fn drain(spy: &mut rollator_can::VirtualEndpoint) -> Vec<ReceivedFrame> {
    std::iter::from_fn(|| spy.try_recv()).collect()
}

#[tokio::test(start_paused = true)]
async fn boot_enable_move_and_stop_with_the_cycle_on_the_control_loop() {
    let rig = rig();
    let mut spy = rig.bus.endpoint();
    // The control loop asks for motion from the start: nothing moves before the drives are
    // enabled by the application.
    rig.control.command(2.0, 2.0);
    running(&rig.master).await;
    sleep(Duration::from_millis(200)).await;
    for d in &rig.drives {
        assert_eq!(d.physical().wheel_speed, 0.0, "no motion before enabling");
    }
    let before_enable = drain(&mut spy);
    assert!(
        rpdo_targets(&before_enable, 0x201).iter().all(|t| *t == 0)
            && !rpdo_targets(&before_enable, 0x201).is_empty(),
        "RPDOs went out, all with a zero target"
    );

    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    sleep(Duration::from_secs(2)).await;
    for id in [rig.left, rig.right] {
        let fb = rig.master.feedback(id).unwrap();
        assert!(
            (fb.wheel_velocity - 2.0).abs() < 0.05,
            "drive {id} at {} rad/s",
            fb.wheel_velocity
        );
    }
    let (l, r) = (rig.drives[0].physical(), rig.drives[1].physical());
    assert!(l.velocity > 0 && r.velocity < 0, "mirrored: {l:?} {r:?}");
    let status = rig.master.status();
    assert!(status.drives.iter().all(|d| d.feedback_fresh));
    assert_eq!(status.bus.cyclic_writer, Some(WriterState::Running));

    rig.control.command(0.0, 0.0);
    sleep(Duration::from_secs(1)).await;
    for d in &rig.drives {
        assert!(
            d.physical().wheel_speed.abs() < 0.05,
            "stopped: {:?}",
            d.physical()
        );
    }
    let stats = rig.master.writer_stats().unwrap();
    assert_eq!(stats.sync_failures + stats.rpdo_failures, 0, "{stats:?}");
    assert!(stats.cycles > 3000, "{stats:?}");
    assert_eq!(stats.last_failure, None);
}

#[tokio::test(start_paused = true)]
async fn sync_leaves_every_millisecond_followed_by_both_rpdos() {
    let rig = rig();
    running(&rig.master).await;
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    rig.control.command(1.0, 1.0);
    let mut spy = rig.bus.endpoint();
    // Past the frames already on their way with the old target.
    sleep(Duration::from_millis(5)).await;
    drain(&mut spy);
    sleep(Duration::from_millis(100)).await;
    let frames = drain(&mut spy);
    let syncs: Vec<_> = frames
        .iter()
        .filter(|f| f.frame == CanFrame::data_std(0x080, &[]))
        .map(|f| f.timestamp)
        .collect();
    assert!((99..=101).contains(&syncs.len()), "{} SYNCs", syncs.len());
    for pair in syncs.windows(2) {
        assert_eq!(pair[1] - pair[0], MS, "SYNC period on the wire");
    }
    // After each SYNC, before the next: both RPDO1s (the writer's) and both TPDO1s (the drives').
    for pair in syncs.windows(2).skip(1) {
        let mut ids: Vec<u32> = frames
            .iter()
            .filter(|f| f.timestamp > pair[0] && f.timestamp < pair[1])
            .filter_map(|f| f.frame.id().map(|i| i.raw()))
            .filter(|id| matches!(id, 0x181 | 0x182 | 0x201 | 0x202))
            .collect();
        ids.sort();
        assert_eq!(ids, [0x181, 0x182, 0x201, 0x202]);
    }
    // Wheel rad/s converted with each drive's units, gear and sign.
    let expected = (30.0 * 2000.0 / std::f64::consts::TAU).round() as i32;
    assert!(rpdo_targets(&frames, 0x201).iter().all(|t| *t == expected));
    assert!(rpdo_targets(&frames, 0x202).iter().all(|t| *t == -expected));
}

#[tokio::test(start_paused = true)]
async fn stale_feedback_zeroes_that_drives_target_in_the_writer() {
    let rig = rig();
    running(&rig.master).await;
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    rig.control.command(2.0, 2.0);
    sleep(Duration::from_secs(1)).await;
    assert!(rig.drives[0].physical().wheel_speed > 1.9);
    // The left drive stops sending TPDO1 (its COB-ID made invalid) but keeps listening.
    rig.master
        .sdo_download(
            rig.left,
            ObjectAddress::new(0x1800, 1),
            &0x8000_0181u32.to_le_bytes(),
        )
        .await
        .unwrap();
    let mut spy = rig.bus.endpoint_with(EndpointOptions {
        filters: vec![CanFilter::standard_exact(0x201)],
        ..Default::default()
    });
    let s = wait(&rig.master, "left feedback stale", |s| {
        !s.drive(rig.left).feedback_fresh
    })
    .await;
    assert!(s.drive(rig.right).feedback_fresh);
    sleep(Duration::from_millis(5)).await;
    drain(&mut spy);
    sleep(Duration::from_secs(1)).await;
    let targets = rpdo_targets(&drain(&mut spy), 0x201);
    assert!(
        !targets.is_empty() && targets.iter().all(|t| *t == 0),
        "{targets:?}"
    );
    assert!(
        rig.drives[0].physical().wheel_speed.abs() < 0.05,
        "left stopped: {:?}",
        rig.drives[0].physical()
    );
    // The mirrored drive's wheel turns with the motor the other way.
    assert!(
        (rig.drives[1].physical().wheel_speed.abs() - 2.0).abs() < 0.05,
        "right goes on"
    );
    // Still enabled: the stop is the master's zero target, not a power-off.
    assert_eq!(rig.drives[0].power_state(), DriveState::OperationEnabled);
}

#[tokio::test(start_paused = true)]
async fn halt_quick_stop_and_fault_reset_travel_in_the_writers_controlword() {
    let rig = rig();
    running(&rig.master).await;
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    rig.control.command(3.0, 3.0);
    sleep(Duration::from_secs(1)).await;
    assert!(rig.drives[0].physical().wheel_speed > 2.5);

    rig.master.set_halt(rig.left, true).unwrap();
    sleep(Duration::from_secs(2)).await;
    assert!(rig.drives[0].physical().wheel_speed.abs() < 0.05, "halted");
    assert_eq!(rig.drives[0].power_state(), DriveState::OperationEnabled);
    rig.master.set_halt(rig.left, false).unwrap();
    sleep(Duration::from_secs(1)).await;
    assert!(
        rig.drives[0].physical().wheel_speed > 2.5,
        "moving after halt"
    );

    rig.master.quick_stop(rig.left).unwrap();
    wait(&rig.master, "left quick stop active", |s| {
        s.drive(rig.left).state == Some(DriveState::QuickStopActive)
    })
    .await;
    sleep(Duration::from_secs(1)).await;
    assert!(rig.drives[0].physical().wheel_speed.abs() < 0.05);

    rig.drives[1].inject_fault(EmcyCode::CONTINUOUS_OVER_CURRENT);
    let s = wait(&rig.master, "right in fault", |s| {
        s.drive(rig.right).state == Some(DriveState::Fault)
    })
    .await;
    assert_eq!(
        s.drive(rig.right).last_emcy.unwrap().0.code,
        EmcyCode::CONTINUOUS_OVER_CURRENT
    );
    sleep(Duration::from_secs(1)).await;
    assert_eq!(
        rig.drives[1].power_state(),
        DriveState::Fault,
        "no reset by itself"
    );
    // The reset's rising edge reaches the drive through the writer's RPDOs.
    rig.master.fault_reset(rig.right).unwrap();
    rig.master.enable(rig.left).unwrap();
    enabled(&rig.master).await;
    sleep(Duration::from_secs(1)).await;
    assert!(
        rig.drives[1].physical().wheel_speed.abs() > 2.5,
        "right moving again"
    );
}

#[tokio::test(start_paused = true)]
async fn a_rebooted_drive_is_reconfigured_and_left_disabled() {
    let rig = rig();
    running(&rig.master).await;
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    rig.control.command(2.0, 2.0);
    sleep(Duration::from_secs(1)).await;
    rig.drives[0].reboot();
    let s = wait(&rig.master, "left rebooted and running again", |s| {
        let d = s.drive(rig.left);
        d.reboots == 1 && d.phase == DrivePhase::Running && d.nmt == Some(NmtState::Operational)
    })
    .await;
    assert_eq!(s.drive(rig.left).goal, Goal::Disabled);
    sleep(Duration::from_secs(1)).await;
    // The writer kept commanding 2 rad/s: the rebooted drive does not follow until enabled.
    assert!(rig.drives[0].physical().wheel_speed.abs() < 0.05);
    assert_ne!(rig.drives[0].power_state(), DriveState::OperationEnabled);
    assert!((rig.drives[1].physical().wheel_speed.abs() - 2.0).abs() < 0.05);
    rig.master.enable(rig.left).unwrap();
    enabled(&rig.master).await;
    sleep(Duration::from_secs(1)).await;
    assert!((rig.drives[0].physical().wheel_speed - 2.0).abs() < 0.05);
}

#[tokio::test(start_paused = true)]
async fn a_stalled_control_loop_gets_the_drives_quick_stopped_over_sdo() {
    let rig = rig();
    running(&rig.master).await;
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    rig.control.command(3.0, 3.0);
    sleep(Duration::from_secs(1)).await;
    assert!(rig.drives[0].physical().wheel_speed > 2.5);
    // In CSV mode a drive without RPDOs holds its last target: the master must act.
    let stalled_at = Instant::now();
    let writer = rig.control.stop().await;
    let s = wait(&rig.master, "writer stalled", |s| {
        s.bus.cyclic_writer == Some(WriterState::Stalled)
    })
    .await;
    let detected = Instant::now() - stalled_at;
    assert!(detected <= Duration::from_millis(25), "{detected:?}");
    assert!(s.drives.iter().all(|d| d.goal == Goal::QuickStop));
    sleep(Duration::from_secs(1)).await;
    for d in &rig.drives {
        assert_eq!(d.power_state(), DriveState::QuickStopActive);
        assert!(d.physical().wheel_speed.abs() < 0.05);
    }
    // When the loop comes back, the drives stay stopped until the application enables them.
    let control = ControlLoop::start(writer);
    control.command(3.0, 3.0);
    wait(&rig.master, "writer running again", |s| {
        s.bus.cyclic_writer == Some(WriterState::Running)
    })
    .await;
    sleep(Duration::from_millis(500)).await;
    assert!(rig.drives[0].physical().wheel_speed.abs() < 0.05);
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    sleep(Duration::from_secs(1)).await;
    assert!(rig.drives[0].physical().wheel_speed > 2.5);
}

#[tokio::test(start_paused = true)]
async fn without_the_bus_task_the_writer_sends_zero_targets() {
    let rig = rig();
    running(&rig.master).await;
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    rig.control.command(3.0, 3.0);
    sleep(Duration::from_secs(1)).await;
    let mut spy = rig.bus.endpoint_with(EndpointOptions {
        filters: vec![CanFilter::standard_exact(0x201)],
        ..Default::default()
    });
    rig.master_task.abort();
    sleep(Duration::from_millis(20)).await;
    drain(&mut spy);
    sleep(Duration::from_millis(100)).await;
    let targets = rpdo_targets(&drain(&mut spy), 0x201);
    assert!(
        !targets.is_empty() && targets.iter().all(|t| *t == 0),
        "{targets:?}"
    );
    sleep(Duration::from_secs(1)).await;
    for d in &rig.drives {
        assert!(d.physical().wheel_speed.abs() < 0.05, "{:?}", d.physical());
        // The master's heartbeat stopped with its task: the drive-side watchdog tripped too.
        assert_eq!(d.power_state(), DriveState::QuickStopActive);
    }
}

/// In CSV mode a step to zero is the drive's hardest stop: with a stop ramp configured, the
/// writer that may no longer move the drives takes their targets down at that ramp.
#[tokio::test(start_paused = true)]
async fn without_the_bus_task_the_writer_ramps_the_targets_to_zero_at_the_stop_ramp() {
    // 10 rad/s^2: 3 rad/s takes 300 ms.
    let rig = rig_with(|external| external.stop_ramp_rad_s2 = 10.0);
    running(&rig.master).await;
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    rig.control.command(3.0, 3.0);
    sleep(Duration::from_secs(1)).await;
    let mut spy = rig.bus.endpoint_with(EndpointOptions {
        filters: vec![CanFilter::standard_exact(0x201)],
        ..Default::default()
    });
    drain(&mut spy);
    rig.master_task.abort();
    sleep(Duration::from_millis(400)).await;
    let targets = rpdo_targets(&drain(&mut spy), 0x201);
    // The target of 3 rad/s in drive units, as it went out before; the ramp's step per 1 ms
    // cycle is 10 rad/s^2 * 1 ms of it.
    let full = targets[0];
    assert!(full > 0, "{targets:?}");
    let step = f64::from(full) * 10.0 * 0.001 / 3.0;
    assert_eq!(targets.last(), Some(&0), "{targets:?}");
    for pair in targets.windows(2) {
        let fall = f64::from(pair[0] - pair[1]);
        assert!(
            (-0.5..=step + 1.0).contains(&fall),
            "a step of {fall} units, the ramp allows {step}: {targets:?}"
        );
    }
    // About 300 ms of ramp (from the bus task's end: the writer sees it gone at once), no
    // step to zero.
    let ramping = targets.iter().filter(|t| **t != 0 && **t != full).count();
    assert!(
        (280..=310).contains(&ramping),
        "{ramping} cycles: {targets:?}"
    );
}

#[tokio::test(start_paused = true)]
async fn shutdown_disables_then_the_writer_goes_quiet() {
    let rig = rig();
    running(&rig.master).await;
    rig.master.enable_all().unwrap();
    enabled(&rig.master).await;
    rig.master.shutdown().unwrap();
    timeout(Duration::from_secs(5), rig.master_task)
        .await
        .expect("the bus task ends")
        .unwrap()
        .unwrap();
    sleep(Duration::from_millis(50)).await;
    for d in &rig.drives {
        assert_eq!(d.power_state(), DriveState::SwitchOnDisabled);
    }
    let mut spy = rig.bus.endpoint();
    sleep(Duration::from_millis(50)).await;
    let from_master: Vec<_> = drain(&mut spy)
        .into_iter()
        .filter(|f| {
            matches!(
                f.frame.id().map(|i| i.raw()),
                Some(0x080 | 0x201 | 0x202 | 0x77F)
            )
        })
        .collect();
    assert!(
        from_master.is_empty(),
        "neither SYNC, RPDO nor the master's heartbeat after the shutdown: {from_master:?}"
    );
    let writer = rig.control.stop().await;
    assert!(writer.counters().snapshot().cycles > 0);
}

#[tokio::test(start_paused = true)]
async fn the_task_driven_bus_has_no_writer() {
    let bus = VirtualBus::new();
    let config = BusConfig::new(vec![DriveConfig::new("left", node(1))]);
    assert_eq!(config.cycle, CycleSource::Task);
    let (master, _task) = rollator_canopen::spawn(bus.endpoint(), config).unwrap();
    let e = master.cyclic_writer(bus.sender()).unwrap_err();
    assert!(e.to_string().contains("CycleSource::External"), "{e}");
    assert!(master.writer_stats().is_none());
}
