use std::time::{Duration, Instant};

use rollator_can::CanFrame;
use rollator_time::Machine;

use super::*;
use crate::cia402::DriveState;
use crate::drive_config::DriveWatchdog;
use crate::master::heartbeat::Liveness;
use crate::object::{ObjectAddress, cia301};
use crate::sdo::{AbortCode, ExpeditedData, InitiateData, SdoRequest};

fn drive_node() -> NodeId {
    NodeId::new(1).unwrap()
}
fn master() -> NodeId {
    NodeId::new(127).unwrap()
}
fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

/// A minimal scripted drive: answers SDOs from a map, so the boot can run to the end.
struct FakeOd {
    values: std::collections::HashMap<ObjectAddress, Vec<u8>>,
    refuse: Option<(ObjectAddress, AbortCode)>,
}

impl FakeOd {
    fn new() -> Self {
        let mut values = std::collections::HashMap::new();
        values.insert(cia301::DEVICE_TYPE, 0x0002_0192u32.to_le_bytes().to_vec());
        FakeOd {
            values,
            refuse: None,
        }
    }

    fn answer(&mut self, frame: &CanFrame) -> Option<SdoResponse> {
        let data = frame.as_data()?;
        if data.id().raw() != 0x601 {
            return None;
        }
        let req = SdoRequest::decode(drive_node(), data.data()).unwrap();
        Some(match req {
            SdoRequest::InitiateDownload {
                address,
                data: InitiateData::Expedited(d),
            } => {
                if let Some((a, code)) = self.refuse
                    && a == address
                {
                    return Some(SdoResponse::Abort { address, code });
                }
                self.values.insert(address, d.as_slice().to_vec());
                SdoResponse::InitiateDownload { address }
            }
            SdoRequest::InitiateUpload { address } => match self.values.get(&address) {
                Some(v) => SdoResponse::InitiateUpload {
                    address,
                    data: InitiateData::Expedited(ExpeditedData::new(v).unwrap()),
                },
                None => SdoResponse::Abort {
                    address,
                    code: AbortCode::NO_OBJECT,
                },
            },
            other => panic!("unexpected {other:?}"),
        })
    }
}

/// Runs the drive against the fake until nothing more is sent; returns the non-SDO frames.
fn pump(d: &mut Drive, od: &mut FakeOd, now: Instant) -> Vec<CanFrame> {
    let mut others = Vec::new();
    while let Some(f) = d.poll_transmit() {
        match od.answer(&f) {
            Some(r) => d.handle_sdo_response(&r, now),
            None => others.push(f),
        }
    }
    others
}

fn boot(d: &mut Drive, od: &mut FakeOd, t0: Instant) -> Vec<CanFrame> {
    d.start(t0);
    let mut sent = pump(d, od, t0);
    d.handle_heartbeat(
        &Heartbeat {
            node: drive_node(),
            state: NmtState::BootUp,
        },
        t0,
    );
    sent.extend(pump(d, od, t0));
    sent
}

fn tpdo1(d: &mut Drive, sw: u16, vel: i32, t: Instant) {
    let mut p = [0u8; 8];
    p[..2].copy_from_slice(&sw.to_le_bytes());
    p[2..6].copy_from_slice(&vel.to_le_bytes());
    d.handle_tpdo(1, &p, t);
}

#[test]
fn boot_resets_configures_verifies_and_starts() {
    let t0 = Instant::now();
    let mut d = Drive::new(DriveConfig::new("left", drive_node()), master()).unwrap();
    let mut od = FakeOd::new();
    let sent = boot(&mut d, &mut od, t0);
    assert_eq!(
        sent.first(),
        Some(&CanFrame::data_std(0x000, &[0x81, 1])),
        "reset node"
    );
    assert_eq!(
        sent.last(),
        Some(&CanFrame::data_std(0x000, &[0x01, 1])),
        "start node"
    );
    assert_eq!(d.phase(), DrivePhase::Running);
    assert_eq!(d.poll_event(), Some(DriveEvent::Started));
    // The watchdog is in the drive.
    assert_eq!(
        od.values[&ObjectAddress::new(0x1016, 1)],
        vec![100, 0, 127, 0]
    );
    assert_eq!(od.values[&cia402::ABORT_CONNECTION_OPTION], vec![3, 0]);
    assert_eq!(od.values[&cia402::QUICK_STOP_OPTION], vec![6, 0]);
    assert_eq!(od.values[&cia402::MODES_OF_OPERATION], vec![9]);
    assert_eq!(
        od.values[&ObjectAddress::new(0x1800, 1)],
        vec![0x81, 0x01, 0, 0]
    );
    assert_eq!(
        od.values[&ObjectAddress::new(0x1803, 1)],
        vec![0x81, 0x04, 0, 0x80]
    );
    let plan = d.boot_plan();
    assert!(plan.iter().filter(|(_, k)| *k == "verify").count() > 10);
}

#[test]
fn refused_watchdog_fails_the_boot_with_the_object_named() {
    let t0 = Instant::now();
    let mut d = Drive::new(DriveConfig::new("right", drive_node()), master()).unwrap();
    let mut od = FakeOd::new();
    od.refuse = Some((ObjectAddress::new(0x1016, 1), AbortCode::NO_SUBINDEX));
    boot(&mut d, &mut od, t0);
    assert_eq!(d.phase(), DrivePhase::Failed);
    let e = d.status().error.unwrap().to_string();
    assert!(
        e.contains("0x1016:01") && e.contains("sub-index does not exist") && e.contains("waived"),
        "{e}"
    );

    // Waived: the drive boots without those writes.
    let mut c = DriveConfig::new("right", drive_node());
    c.watchdog = DriveWatchdog::Waived;
    let mut d = Drive::new(c, master()).unwrap();
    boot(&mut d, &mut od, t0);
    assert_eq!(d.phase(), DrivePhase::Running);
}

#[test]
fn verify_mismatch_and_wrong_device_type() {
    let t0 = Instant::now();
    let mut od = FakeOd::new();
    od.values
        .insert(cia301::DEVICE_TYPE, 0x0000_0191u32.to_le_bytes().to_vec());
    let mut d = Drive::new(DriveConfig::new("left", drive_node()), master()).unwrap();
    boot(&mut d, &mut od, t0);
    assert!(matches!(
        d.status().error,
        Some(DriveError::DeviceType { found: 0x191, .. })
    ));
}

#[test]
fn unsupported_mode_is_refused_and_a_missing_0x6502_is_tolerated() {
    let t0 = Instant::now();
    // Profile velocity only (bit 2); the default configuration asks for CSV.
    let mut od = FakeOd::new();
    od.values.insert(
        cia402::SUPPORTED_DRIVE_MODES,
        0x0000_0004u32.to_le_bytes().to_vec(),
    );
    let mut d = Drive::new(DriveConfig::new("left", drive_node()), master()).unwrap();
    boot(&mut d, &mut od, t0);
    let e = d.status().error.unwrap().to_string();
    assert!(
        e.contains("mode of operation 9") && e.contains("0x6502"),
        "{e}"
    );
    // The fake has no 0x6502 by default: the boot goes on.
    let mut d = Drive::new(DriveConfig::new("left", drive_node()), master()).unwrap();
    boot(&mut d, &mut FakeOd::new(), t0);
    assert_eq!(d.phase(), DrivePhase::Running);
}

#[test]
fn boot_up_timeout_then_late_boot_up_recovers() {
    let t0 = Instant::now();
    let mut d = Drive::new(DriveConfig::new("left", drive_node()), master()).unwrap();
    d.start(t0);
    assert_eq!(d.poll_timeout(), Some(t0 + Duration::from_secs(5)));
    d.handle_timeout(t0 + Duration::from_secs(5));
    assert_eq!(d.phase(), DrivePhase::Failed);
    assert!(
        d.status()
            .error
            .unwrap()
            .to_string()
            .contains("no boot-up message within 5s")
    );
    let mut od = FakeOd::new();
    d.handle_heartbeat(
        &Heartbeat {
            node: drive_node(),
            state: NmtState::BootUp,
        },
        t0 + ms(6000),
    );
    pump(&mut d, &mut od, t0);
    assert_eq!(d.phase(), DrivePhase::Running);
    assert_eq!(d.status().error, None);
}

fn running() -> (Drive, Instant) {
    let t0 = Instant::now();
    let mut d = Drive::new(DriveConfig::new("left", drive_node()), master()).unwrap();
    let mut od = FakeOd::new();
    boot(&mut d, &mut od, t0);
    while d.poll_event().is_some() {}
    (d, t0)
}

fn rpdo(d: &mut Drive, t: Instant) -> (u16, i32) {
    d.on_sync(t);
    let f = d.poll_transmit().unwrap();
    let b = f.as_data().unwrap().data().to_vec();
    assert_eq!(f.id().unwrap().raw(), 0x201);
    (
        u16::from_le_bytes([b[0], b[1]]),
        i32::from_le_bytes([b[2], b[3], b[4], b[5]]),
    )
}

#[test]
fn enable_walks_the_state_machine_and_velocity_flows_only_when_enabled() {
    let (mut d, t0) = running();
    d.set_target(1.0, t0).unwrap();
    assert_eq!(rpdo(&mut d, t0), (0x0000, 0), "disabled by default");
    d.enable();
    let steps = [(0x0250, 0x0006), (0x0231, 0x0007), (0x0233, 0x000F)];
    for (k, (sw, cw)) in steps.into_iter().enumerate() {
        let t = t0 + ms(k as u64 + 1);
        tpdo1(&mut d, sw, 0, t);
        assert_eq!(rpdo(&mut d, t), (cw, 0), "statusword 0x{sw:04X}");
    }
    let t = t0 + ms(4);
    d.set_target(1.0, t).unwrap();
    tpdo1(&mut d, 0x0237, 0, t);
    let (cw, v) = rpdo(&mut d, t);
    assert_eq!(cw, 0x000F);
    assert_eq!(v, d.config().units.wheel_velocity_to_drive(1.0));
    // Halt keeps the drive enabled with bit 8.
    d.set_halt(true);
    assert_eq!(rpdo(&mut d, t).0, 0x010F);
    d.set_halt(false);
    // Quick stop.
    d.quick_stop();
    assert_eq!(rpdo(&mut d, t), (0x0002, 0));
    // The application stopped commanding: target drops to zero.
    d.enable();
    tpdo1(&mut d, 0x0237, 0, t0 + ms(200));
    assert_eq!(rpdo(&mut d, t0 + ms(200)), (0x000F, 0));
    assert!(d.set_target(f64::NAN, t).is_err());
}

#[test]
fn stale_feedback_zeroes_the_target() {
    let (mut d, t0) = running();
    d.enable();
    tpdo1(&mut d, 0x0237, 0, t0);
    d.set_target(2.0, t0 + ms(30)).unwrap();
    let (_, v) = rpdo(&mut d, t0 + ms(30));
    assert_eq!(v, 0, "TPDO1 is 30 ms old, over the 20 ms feedback timeout");
    assert!(!d.status().feedback_fresh);
}

#[test]
fn fault_reset_is_a_rising_edge_and_only_on_request() {
    let (mut d, t0) = running();
    d.enable();
    tpdo1(&mut d, 0x0208, 0, t0);
    assert_eq!(rpdo(&mut d, t0).0, 0x0000, "no automatic fault reset");
    assert!(matches!(d.status().error, Some(DriveError::Fault { .. })));
    // Past the enable timeout: still waiting for the reset, not an enable timeout.
    tpdo1(&mut d, 0x0208, 0, t0 + ms(1500));
    assert_eq!(rpdo(&mut d, t0 + ms(1500)).0, 0x0000);
    assert_eq!(d.status().goal, Goal::Enabled);
    d.fault_reset();
    assert_eq!(rpdo(&mut d, t0).0, 0x0080);
    assert_eq!(
        rpdo(&mut d, t0).0,
        0x0000,
        "bit 7 dropped to make a new edge"
    );
    assert_eq!(rpdo(&mut d, t0).0, 0x0080);
    tpdo1(&mut d, 0x0250, 0, t0);
    assert_eq!(rpdo(&mut d, t0).0, 0x0006, "back on the way to enabled");
}

#[test]
fn enable_timeout_reports_the_stuck_state() {
    let (mut d, t0) = running();
    d.enable();
    tpdo1(&mut d, 0x0250, 0, t0);
    rpdo(&mut d, t0);
    tpdo1(&mut d, 0x0250, 0, t0 + ms(1001));
    rpdo(&mut d, t0 + ms(1001));
    let e = d.status().error.unwrap().to_string();
    assert!(e.contains("stuck in switch on disabled"), "{e}");
    assert_eq!(d.status().goal, Goal::Disabled);
}

#[test]
fn reboot_reconfigures_and_heartbeat_loss_is_reported() {
    let (mut d, t0) = running();
    let hb = |state| Heartbeat {
        node: drive_node(),
        state,
    };
    d.handle_heartbeat(&hb(NmtState::Operational), t0 + ms(10));
    assert_eq!(d.status().heartbeat, Liveness::Alive);
    d.handle_timeout(t0 + ms(110));
    let s = d.status();
    assert_eq!(s.heartbeat, Liveness::Lost);
    assert!(matches!(
        s.error,
        Some(DriveError::HeartbeatLost {
            last_state: Some(NmtState::Operational),
            ..
        })
    ));
    d.enable();
    d.handle_heartbeat(&hb(NmtState::BootUp), t0 + ms(200));
    assert_eq!(d.phase(), DrivePhase::Configuring);
    assert_eq!(d.status().reboots, 1);
    assert_eq!(
        d.status().goal,
        Goal::Disabled,
        "a rebooted drive is not re-enabled by itself"
    );
    let mut od = FakeOd::new();
    pump(&mut d, &mut od, t0 + ms(200));
    assert_eq!(d.phase(), DrivePhase::Running);
}

#[test]
fn feedback_is_converted_to_si() {
    let (mut d, t0) = running();
    let counts_per_wheel_rad = 30.0 * 2000.0 / std::f64::consts::TAU;
    let mut p = [0u8; 8];
    p[..2].copy_from_slice(&0x0237u16.to_le_bytes());
    p[2..6].copy_from_slice(&((2.0 * counts_per_wheel_rad) as i32).to_le_bytes());
    p[6..8].copy_from_slice(&(-250i16).to_le_bytes());
    d.handle_tpdo(1, &p, t0);
    d.handle_tpdo(2, &60_000i32.to_le_bytes(), t0 + ms(1));
    let f = d.feedback().unwrap();
    assert_eq!(f.state, Some(DriveState::OperationEnabled));
    assert!((f.wheel_velocity - 2.0).abs() < 1e-3);
    assert!((f.wheel_position.unwrap() - std::f64::consts::TAU).abs() < 1e-9);
    assert_eq!(f.torque_per_mille, Some(-250));
    assert_eq!(f.position_received, Some(t0 + ms(1)));
    d.handle_tpdo(1, &[0; 3], t0);
    assert!(matches!(
        std::iter::from_fn(|| d.poll_event()).last(),
        Some(DriveEvent::BadPdo { number: 1, len: 3 })
    ));
}

#[test]
fn a_drive_that_drops_out_of_operational_is_started_again_and_left_disabled() {
    let (mut d, t0) = running();
    let hb = |state| Heartbeat {
        node: drive_node(),
        state,
    };
    d.handle_heartbeat(&hb(NmtState::Operational), t0 + ms(10));
    d.enable();
    while d.poll_transmit().is_some() {}
    // Its reaction to a lost master heartbeat (0x1029 = 0): pre-operational, no PDOs.
    d.handle_heartbeat(&hb(NmtState::PreOperational), t0 + ms(20));
    assert_eq!(
        d.poll_transmit(),
        Some(CanFrame::data_std(0x000, &[0x01, 1])),
        "NMT start"
    );
    let s = d.status();
    assert_eq!(s.goal, Goal::Disabled);
    assert!(
        matches!(
            s.error,
            Some(DriveError::LeftOperational {
                state: NmtState::PreOperational,
                ..
            })
        ),
        "{:?}",
        s.error
    );
    d.handle_heartbeat(&hb(NmtState::Operational), t0 + ms(30));
    assert_eq!(d.status().error, None, "cleared once it is back");
    assert_eq!(d.status().goal, Goal::Disabled, "not re-enabled by itself");
}

/// An enabled drive rolling at `wheel_rad_s` (0.5 m/s on the 0.1 m wheel: 5 rad/s), its
/// heartbeat heard at `t0 + 10 ms`; returns the time of its last TPDO.
fn rolling(d: &mut Drive, t0: Instant, wheel_rad_s: f64) -> Instant {
    d.handle_heartbeat(
        &Heartbeat {
            node: drive_node(),
            state: NmtState::Operational,
        },
        t0 + ms(10),
    );
    d.enable();
    let raw = d.config().units.wheel_velocity_to_drive(wheel_rad_s);
    let t = t0 + ms(11);
    tpdo1(d, 0x0237, raw, t);
    d.set_target(wheel_rad_s, t).unwrap();
    assert_eq!(rpdo(d, t).0, 0x000F);
    while d.poll_transmit().is_some() {}
    while d.poll_event().is_some() {}
    t
}

/// Runs the drive's quick stop as the drive does it, in *Quick stop active* from the first
/// 0x0002 on, at `decel` rad/s² from `v0`, a TPDO and a cycle every millisecond from
/// `from`; returns the controlwords and the speed of each cycle, until the first 0x0000 or
/// `for_ms`.
fn quick_stop_run(
    d: &mut Drive,
    from: Instant,
    v0: f64,
    decel: f64,
    for_ms: u64,
) -> Vec<(u16, f64)> {
    let mut out = Vec::new();
    let mut stopping = false;
    let mut v = v0;
    for k in 1..=for_ms {
        let t = from + ms(k);
        if stopping {
            v = (v - decel * 0.001).max(0.0);
        }
        let sw = if stopping { 0x0217 } else { 0x0237 };
        let raw = d.config().units.wheel_velocity_to_drive(v);
        tpdo1(d, sw, raw, t);
        let (cw, target) = rpdo(d, t);
        assert_eq!(target, 0, "no velocity while being disabled");
        out.push((cw, v));
        if cw == 0x0002 {
            stopping = true;
        }
        if cw == 0x0000 {
            break;
        }
    }
    out
}

#[test]
fn a_rolling_drive_whose_heartbeat_is_lost_is_quick_stopped_and_disabled_only_at_standstill() {
    let (mut d, t0) = running();
    let t = rolling(&mut d, t0, 5.0);
    // The heartbeat consumer fires 100 ms after the heartbeat at 10 ms; the TPDOs go on.
    let lost_at = t0 + ms(110);
    let raw = d.config().units.wheel_velocity_to_drive(5.0);
    tpdo1(&mut d, 0x0237, raw, lost_at);
    d.handle_timeout(lost_at);
    assert!(t < lost_at);
    let s = d.status();
    assert!(matches!(s.error, Some(DriveError::HeartbeatLost { .. })));
    assert_eq!(s.goal, Goal::Disabled, "the end state: disabled");
    assert!(s.disabling_at_standstill);
    // The application's own quick stop on the same fault changes nothing of that.
    d.quick_stop();
    // 5 rad/s at the drive's quick stop (31.4 rad/s²): still in 159 ms.
    let run = quick_stop_run(&mut d, lost_at, 5.0, 31.4, 1000);
    let first_off = run.iter().position(|&(cw, _)| cw == 0x0000).unwrap();
    assert!(
        run[..first_off].iter().all(|&(cw, _)| cw == 0x0002),
        "quick stop until then"
    );
    // The cycle's TPDO came first: the power goes off on the first speed under 0.05 rad/s.
    let v_at_off = run[first_off].1;
    assert!(v_at_off < 0.05, "disabled at {v_at_off} rad/s");
    assert!(run[first_off - 1].1 >= 0.05);
    assert!((155..=165).contains(&first_off), "{first_off} ms");
    let s = d.status();
    assert_eq!(s.goal, Goal::Disabled);
    assert!(!s.disabling_at_standstill);
    // Disabled it stays.
    tpdo1(&mut d, 0x0250, 0, lost_at + ms(400));
    assert_eq!(rpdo(&mut d, lost_at + ms(400)).0, 0x0000);
}

#[test]
fn a_rolling_drive_that_left_operational_is_disabled_only_at_standstill() {
    let (mut d, t0) = running();
    rolling(&mut d, t0, 5.0);
    // Its watchdog fired (the master's heartbeat late): it quick-stops on its own (0x6007 =
    // 3) and goes pre-operational (0x1029 = 0): no TPDO for a while.
    let left_at = t0 + ms(120);
    d.handle_heartbeat(
        &Heartbeat {
            node: drive_node(),
            state: NmtState::PreOperational,
        },
        left_at,
    );
    assert_eq!(
        d.poll_transmit(),
        Some(CanFrame::data_std(0x000, &[0x01, 1])),
        "NMT start"
    );
    assert!(matches!(
        d.status().error,
        Some(DriveError::LeftOperational { .. })
    ));
    assert_eq!(d.status().goal, Goal::Disabled);
    assert!(d.status().disabling_at_standstill);
    // Without feedback (pre-operational) its speed is unknown: quick stop, not off.
    for k in 1..=30 {
        assert_eq!(rpdo(&mut d, left_at + ms(k)).0, 0x0002);
    }
    // Operational again, in Quick stop active, 60 ms into its own ramp from 5 rad/s.
    let back = left_at + ms(30);
    let run = quick_stop_run(&mut d, back, 5.0 - 31.4 * 0.06, 31.4, 1000);
    let first_off = run.iter().position(|&(cw, _)| cw == 0x0000).unwrap();
    assert!(run[..first_off].iter().all(|&(cw, _)| cw == 0x0002));
    assert!(run[first_off].1 < 0.05 && run[first_off - 1].1 >= 0.05);
    assert!((95..=105).contains(&first_off), "{first_off} ms");
    assert!(!d.status().disabling_at_standstill);
}

#[test]
fn a_drive_at_standstill_is_disabled_at_once_and_one_without_a_standstill_after_the_timeout() {
    // At standstill (fresh feedback under 0.05 rad/s): off at the next cycle.
    let (mut d, t0) = running();
    rolling(&mut d, t0, 0.02);
    let lost_at = t0 + ms(110);
    let raw = d.config().units.wheel_velocity_to_drive(0.02);
    tpdo1(&mut d, 0x0237, raw, lost_at);
    d.handle_timeout(lost_at);
    assert!(!d.status().disabling_at_standstill);
    assert_eq!(rpdo(&mut d, lost_at).0, 0x0000);

    // Stale feedback says nothing: a quick stop first.
    let (mut d, t0) = running();
    rolling(&mut d, t0, 0.0);
    d.handle_timeout(t0 + ms(110));
    assert!(d.status().disabling_at_standstill, "feedback 99 ms old");

    // A wheel that does not come to rest (pushed, or a drive that takes no quick stop): off
    // after the standstill timeout (1 s), not before.
    let (mut d, t0) = running();
    rolling(&mut d, t0, 5.0);
    let lost_at = t0 + ms(110);
    d.handle_timeout(lost_at);
    let run = quick_stop_run(&mut d, lost_at, 5.0, 0.0, 2000);
    assert_eq!(run.len(), 1000, "off at the timeout");
    assert_eq!(run.last().unwrap().0, 0x0000);
    assert!(run[..999].iter().all(|&(cw, _)| cw == 0x0002));

    // A drive in Fault is off already: disabled at once. So is one never heard of.
    let (mut d, t0) = running();
    rolling(&mut d, t0, 5.0);
    tpdo1(&mut d, 0x0208, 0, t0 + ms(20));
    d.handle_timeout(t0 + ms(110));
    assert!(!d.status().disabling_at_standstill);
    let (mut d, t0) = running();
    d.handle_heartbeat(
        &Heartbeat {
            node: drive_node(),
            state: NmtState::Operational,
        },
        t0,
    );
    d.handle_timeout(t0 + ms(100));
    assert!(!d.status().disabling_at_standstill);
}

#[test]
fn the_application_can_re_enable_during_the_stop_before_the_disable() {
    let (mut d, t0) = running();
    rolling(&mut d, t0, 5.0);
    d.handle_timeout(t0 + ms(110));
    assert!(d.status().disabling_at_standstill);
    d.enable();
    assert!(!d.status().disabling_at_standstill);
    tpdo1(&mut d, 0x0237, 0, t0 + ms(111));
    d.set_target(1.0, t0 + ms(111)).unwrap();
    assert_eq!(rpdo(&mut d, t0 + ms(111)).0, 0x000F);
}
