//! The control cycle's safety behaviour, driven step by step on a clock the test owns.

mod common;

use std::time::{Duration, Instant};

use rollator_control::{Controller, ControllerConfig, Odometry, StopReason, Twist};
use rollator_runtime::{
    ControlCycle, CycleConfig, CycleReport, DriverSide, FaultCode, FeetSample, HandleSample,
    OdometrySample, RealtimeConfig, RuntimeError, RuntimeState, RuntimeStop, ThreadConfig, spawn,
};
use rollator_time::ManualClock;

const PERIOD: Duration = Duration::from_millis(1);

struct Rig {
    cycle: ControlCycle,
    driver: DriverSide,
    clock: ManualClock,
    scheduled: Instant,
    odometry: Twist,
    feet_sequence: u64,
}

impl Rig {
    fn new(config: CycleConfig) -> Self {
        let controller = Controller::new(ControllerConfig::default()).unwrap();
        let (cycle, driver) = ControlCycle::new(controller, config).unwrap();
        let clock = ManualClock::new();
        Self {
            cycle,
            driver,
            scheduled: clock.peek(),
            clock,
            odometry: Twist::default(),
            feet_sequence: 0,
        }
    }

    /// Publishes what the drivers would, stamped now.
    fn feed(&mut self, force: f64, handle: bool, feet: bool, odometry: bool) {
        let now = self.clock.peek();
        if handle {
            self.driver.handle.publish(HandleSample {
                force,
                moment: 0.0,
                stamp: now,
            });
        }
        if feet {
            self.feet_sequence += 1;
            self.driver.feet.publish(FeetSample {
                measurement: common::feet_measurement(-0.4, 0.0, self.feet_sequence, now),
                stamp: now,
            });
        }
        if odometry {
            self.driver.odometry.publish(OdometrySample {
                odometry: Odometry::Body(self.odometry),
                stamp: now,
            });
        }
    }

    /// Runs one cycle on time and moves the clock to the next period; the robot follows the
    /// command exactly (ideal wheels).
    fn step(&mut self) -> CycleReport {
        self.cycle.run(self.scheduled, &self.clock, &mut ());
        self.scheduled += PERIOD;
        self.clock.set(self.scheduled);
        let report = self.driver.reports.read().expect("a report every cycle");
        self.odometry = self.cycle.controller().drive().twist(report.command);
        report
    }

    fn run_fed(&mut self, cycles: usize, force: f64) -> CycleReport {
        let mut last = None;
        for _ in 0..cycles {
            self.feed(force, true, true, true);
            last = Some(self.step());
        }
        last.unwrap()
    }
}

#[test]
fn commands_stay_zero_until_armed_then_follow_the_push() {
    let mut rig = Rig::new(CycleConfig::default());
    for _ in 0..500 {
        rig.feed(20.0, true, true, true);
        let report = rig.step();
        assert_eq!(report.state, RuntimeState::Disarmed);
        assert_eq!(report.command.left, 0.0);
        assert_eq!(report.command.right, 0.0);
        let command = rig.driver.commands.read().unwrap();
        assert!(!command.motion_enabled);
        assert_eq!(command.wheels.left, 0.0);
    }
    rig.driver.control.arm();
    let report = rig.run_fed(1000, 20.0);
    assert_eq!(report.state, RuntimeState::Running);
    assert!(rig.driver.commands.read().unwrap().motion_enabled);
    assert!(
        report.command.left > 0.5 && report.command.right > 0.5,
        "armed: a 20 N push drives both wheels forward, got {:?}",
        report.command
    );
}

#[test]
fn stale_handle_forces_ramp_to_zero_and_resume_from_rest_when_fresh() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.arm();
    let moving = rig.run_fed(1500, 20.0);
    assert!(moving.controller.applied.v > 0.2, "moving: {moving:?}");

    // The JR3 driver goes silent; feet and odometry keep coming.
    let mut previous = moving.controller.applied.v;
    let mut first_stale = None;
    let mut stopped_at = None;
    for k in 0..2000usize {
        rig.feed(20.0, false, true, true);
        let report = rig.step();
        if report.stale.handle && first_stale.is_none() {
            first_stale = Some(k);
        }
        let v = rig.odometry.v;
        if first_stale.is_some() {
            assert_eq!(
                report.state,
                RuntimeState::Stopping(RuntimeStop::StaleInput)
            );
            assert!(v <= previous + 1e-12, "the ramp only decelerates");
            if v == 0.0 && stopped_at.is_none() {
                stopped_at = Some(k);
            }
        }
        previous = v;
    }
    let first_stale = first_stale.expect("the handle input went stale");
    // 10 ms timeout at 1 kHz.
    assert!(
        (9..=11).contains(&first_stale),
        "stale after {first_stale} cycles"
    );
    let stopped_at = stopped_at.expect("came to rest");
    // Ramp at limits.stop_deceleration (1 m/s^2 by default); ideal wheels follow it, so the
    // pacing never holds it back.
    let ramp_cycles = stopped_at - first_stale;
    let expected = (moving.controller.applied.v / 1.0 * 1000.0) as usize;
    assert!(
        ramp_cycles.abs_diff(expected) <= 2,
        "ramp took {ramp_cycles} cycles, expected about {expected}"
    );

    // Fresh again: back to running, from rest (the controller was reset).
    rig.feed(0.0, true, true, true);
    let report = rig.step();
    assert_eq!(report.state, RuntimeState::Running);
    let report = rig.run_fed(1000, 20.0);
    assert!(report.controller.applied.v > 0.2);
}

#[test]
fn feet_never_received_means_no_motion_when_feet_are_required() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.arm();
    for _ in 0..500 {
        rig.feed(20.0, true, false, true);
        let report = rig.step();
        assert!(report.stale.feet);
        assert_eq!(report.command.left, 0.0);
        assert_eq!(report.command.right, 0.0);
        assert_eq!(
            report.state,
            RuntimeState::Stopping(RuntimeStop::StaleInput)
        );
    }
    // Without the feet requirement (nominal policy) the same inputs move the robot.
    let mut rig = Rig::new(CycleConfig {
        feet_timeout: None,
        ..CycleConfig::default()
    });
    let controller_config = ControllerConfig {
        policy: rollator_control::Policy::Nominal,
        ..ControllerConfig::default()
    };
    let (cycle, driver) = ControlCycle::new(
        Controller::new(controller_config).unwrap(),
        CycleConfig {
            feet_timeout: None,
            ..CycleConfig::default()
        },
    )
    .unwrap();
    rig.cycle = cycle;
    rig.driver = driver;
    rig.driver.control.arm();
    let mut report = rig.step();
    for _ in 0..1000 {
        rig.feed(20.0, true, false, true);
        report = rig.step();
    }
    assert!(!report.stale.any());
    assert!(report.command.left > 0.5, "{report:?}");
}

#[test]
fn stale_odometry_stops_too() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.arm();
    rig.run_fed(1000, 20.0);
    let mut report = rig.step();
    for _ in 0..1000 {
        rig.feed(20.0, true, true, false);
        report = rig.step();
    }
    assert!(report.stale.odometry && !report.stale.handle);
    assert_eq!(report.command.left, 0.0);
    assert_eq!(
        report.state,
        RuntimeState::Stopping(RuntimeStop::StaleInput)
    );
}

#[test]
fn a_late_cycle_is_counted_and_reaches_the_controller_as_a_large_dt() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.arm();
    rig.run_fed(500, 20.0);
    assert_eq!(rig.cycle.overruns(), 0);
    // The thread wakes 20 ms late (beyond max_time_step = 10 ms).
    rig.clock.advance(20 * PERIOD);
    // Inputs are fresh (the drivers kept running).
    rig.feed(20.0, true, true, true);
    let outcome = rig.cycle.run(rig.scheduled, &rig.clock, &mut ());
    assert!(outcome.record.overrun);
    assert_eq!(outcome.record.lateness, 20 * PERIOD);
    assert_eq!(
        outcome.record.controller_stop,
        Some(StopReason::MissedDeadline)
    );
    assert_eq!(rig.cycle.overruns(), 1);
    // One miss alone does not latch.
    rig.scheduled = rig.clock.peek() + PERIOD;
    rig.clock.set(rig.scheduled);
    let report = rig.run_fed(10, 20.0);
    assert_eq!(report.state, RuntimeState::Running);
    assert_eq!(report.consecutive_overruns, 0);
}

#[test]
fn consecutive_overruns_latch_a_stop_until_cleared_and_rearmed() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.arm();
    rig.run_fed(1000, 20.0);

    // Every cycle now takes 1.5 periods: its end is read 1.5 periods after its start.
    rig.clock.set_step_per_read(PERIOD * 3 / 2);
    let mut latched_after = None;
    for k in 1..=5 {
        rig.feed(20.0, true, true, true);
        let outcome = rig.cycle.run(rig.scheduled, &rig.clock, &mut ());
        assert!(outcome.record.overrun);
        rig.scheduled = rig.clock.peek();
        if latched_after.is_none() && matches!(outcome.record.state, RuntimeState::Latched(_)) {
            latched_after = Some(k);
        }
    }
    // Three overruns, latched at the start of the fourth cycle.
    assert_eq!(latched_after, Some(4));
    assert_eq!(rig.cycle.overruns(), 5);

    // Timing is healthy again, but the stop stays latched; arming is ignored.
    rig.clock.set_step_per_read(Duration::ZERO);
    rig.driver.control.arm();
    let report = rig.run_fed(2000, 20.0);
    assert_eq!(report.state, RuntimeState::Latched(RuntimeStop::Overruns));
    assert_eq!(report.command.left, 0.0);
    assert!(!rig.driver.commands.read().unwrap().motion_enabled);

    rig.driver.control.clear_latched_stop();
    let report = rig.run_fed(10, 20.0);
    assert_eq!(report.state, RuntimeState::Disarmed);
    assert_eq!(report.command.left, 0.0);
    rig.driver.control.arm();
    let report = rig.run_fed(1000, 20.0);
    assert_eq!(report.state, RuntimeState::Running);
    assert!(report.command.left > 0.5);
}

#[test]
fn disarm_ramps_down_then_disarms() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.arm();
    let moving = rig.run_fed(1500, 20.0);
    assert!(moving.controller.applied.v > 0.2);
    rig.driver.control.disarm();
    let report = rig.run_fed(1, 20.0);
    assert_eq!(report.state, RuntimeState::Stopping(RuntimeStop::Disarmed));
    assert!(
        rig.odometry.v > 0.0,
        "no jump to zero: the ramp decelerates"
    );
    let report = rig.run_fed(2000, 20.0);
    assert_eq!(report.state, RuntimeState::Disarmed);
    assert_eq!(report.command.left, 0.0);
}

#[test]
fn bad_config_is_named() {
    let controller = Controller::new(ControllerConfig::default()).unwrap();
    let error = ControlCycle::new(
        controller,
        CycleConfig {
            overrun_latch_after: 0,
            ..CycleConfig::default()
        },
    )
    .unwrap_err();
    assert!(error.to_string().contains("overrun_latch_after"), "{error}");

    let controller = Controller::new(ControllerConfig::default()).unwrap();
    let (cycle, _driver) = ControlCycle::new(controller, CycleConfig::default()).unwrap();
    let realtime = RealtimeConfig {
        priority: 0,
        allow_non_realtime: true,
        ..RealtimeConfig::default()
    };
    let error = spawn(
        cycle,
        (),
        ThreadConfig {
            realtime,
            on_start: None,
            on_stop: None,
        },
    )
    .unwrap_err();
    assert!(matches!(
        error,
        RuntimeError::Config {
            key: "realtime.priority",
            ..
        }
    ));
    assert!(error.to_string().contains("realtime.priority"), "{error}");
}

#[test]
fn the_thread_runs_cycles_and_shutdown_joins_it() {
    let controller = Controller::new(ControllerConfig::default()).unwrap();
    let (cycle, mut driver) = ControlCycle::new(controller, CycleConfig::default()).unwrap();
    let realtime = RealtimeConfig {
        allow_non_realtime: true,
        lock_memory: false,
        ..RealtimeConfig::default()
    };
    let thread = spawn(
        cycle,
        (),
        ThreadConfig {
            realtime,
            on_start: None,
            on_stop: None,
        },
    )
    .unwrap();
    // Generous: a loaded machine may be slow, but cycles must come.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while driver.reports.read().map_or(0, |r| r.cycle) < 20 {
        assert!(std::time::Instant::now() < deadline, "no cycles ran");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Never armed, so the thread only ever commanded zero.
    let mut records = 0;
    while let Some(record) = driver.diagnostics.pop() {
        assert_eq!(record.command.left, 0.0);
        // (A loaded test machine may overrun and latch; it must never run.)
        assert!(
            matches!(
                record.state,
                RuntimeState::Disarmed | RuntimeState::Latched(_)
            ),
            "{record:?}"
        );
        records += 1;
    }
    assert!(records >= 1);
    let (cycle, ()) = thread.shutdown().unwrap();
    let ran = cycle.cycles();
    assert!(ran >= 20);
    // Joined: nothing runs any more.
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(driver.reports.read().map(|r| r.cycle), Some(ran));
}

// --- Sticky stops: requests made in one period are all seen, and stops win. ---

fn moving_rig() -> (Rig, CycleReport) {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.arm();
    let moving = rig.run_fed(1500, 20.0);
    assert_eq!(moving.state, RuntimeState::Running);
    assert!(moving.controller.applied.v > 0.2, "moving: {moving:?}");
    (rig, moving)
}

/// Runs fed cycles with a strong push until the command is zero; checks on the way that the
/// state is `state` and the speed only decreases. Returns the cycles it took.
fn ramp_to_rest(rig: &mut Rig, state: RuntimeState) -> usize {
    let mut previous = rig.odometry.v;
    for k in 1..=5000 {
        let report = rig.run_fed(1, 30.0);
        if report.command.left == 0.0 && report.command.right == 0.0 {
            return k;
        }
        assert_eq!(report.state, state, "cycle {k} of the ramp");
        assert!(
            rig.odometry.v <= previous + 1e-12,
            "the ramp only decelerates"
        );
        previous = rig.odometry.v;
    }
    panic!("never came to rest");
}

#[test]
fn disarm_then_arm_in_one_period_still_stops_and_stays_disarmed() {
    let (mut rig, _) = moving_rig();
    rig.driver.control.disarm();
    rig.driver.control.arm();
    let report = rig.run_fed(1, 20.0);
    assert_eq!(report.state, RuntimeState::Stopping(RuntimeStop::Disarmed));
    ramp_to_rest(&mut rig, RuntimeState::Stopping(RuntimeStop::Disarmed));
    // The arm that came with the disarm was dropped: the robot stays disarmed, still pushed.
    let report = rig.run_fed(1000, 30.0);
    assert_eq!(report.state, RuntimeState::Disarmed);
    assert_eq!(report.command.left, 0.0);
    assert!(!rig.driver.commands.read().unwrap().motion_enabled);
    // A new arm afterwards works.
    rig.driver.control.arm();
    let report = rig.run_fed(1000, 20.0);
    assert_eq!(report.state, RuntimeState::Running);
    assert!(report.command.left > 0.5);
}

#[test]
fn arm_then_disarm_in_one_period_stops_too() {
    let (mut rig, _) = moving_rig();
    rig.driver.control.arm();
    rig.driver.control.disarm();
    let report = rig.run_fed(1, 20.0);
    assert_eq!(report.state, RuntimeState::Stopping(RuntimeStop::Disarmed));
    ramp_to_rest(&mut rig, RuntimeState::Stopping(RuntimeStop::Disarmed));
    assert_eq!(rig.run_fed(10, 20.0).state, RuntimeState::Disarmed);
}

#[test]
fn fault_stop_ramps_at_the_stop_deceleration_and_latches_until_cleared_and_rearmed() {
    let (mut rig, moving) = moving_rig();
    let fault = RuntimeState::Latched(RuntimeStop::Fault(FaultCode(3)));
    rig.driver.control.fault_stop(FaultCode(3));
    let report = rig.run_fed(1, 20.0);
    assert_eq!(report.state, fault);
    assert!(
        rig.odometry.v > 0.0,
        "no jump to zero: the ramp decelerates"
    );
    assert!(
        rig.driver.commands.read().unwrap().motion_enabled,
        "drives stay enabled during the ramp"
    );
    let ramp_cycles = 1 + ramp_to_rest(&mut rig, fault);
    // limits.stop_deceleration is 1 m/s^2 by default: v / 1.0 seconds at 1 kHz (ideal wheels:
    // the pacing never holds the ramp back).
    let expected = (moving.controller.applied.v / 1.0 * 1000.0) as usize;
    assert!(
        ramp_cycles.abs_diff(expected) <= 2,
        "ramp took {ramp_cycles} cycles, expected about {expected}"
    );
    // Latched: a push, an arm, time: nothing moves.
    rig.driver.control.arm();
    let report = rig.run_fed(2000, 30.0);
    assert_eq!(report.state, fault);
    assert_eq!(report.command.left, 0.0);
    assert!(!rig.driver.commands.read().unwrap().motion_enabled);
    // Cleared: disarmed; armed again: moving.
    rig.driver.control.clear_latched_stop();
    assert_eq!(rig.run_fed(10, 20.0).state, RuntimeState::Disarmed);
    rig.driver.control.arm();
    let report = rig.run_fed(1000, 20.0);
    assert_eq!(report.state, RuntimeState::Running);
    assert!(report.command.left > 0.5);
}

#[test]
fn fault_then_clear_then_arm_in_one_period_stays_latched() {
    let (mut rig, _) = moving_rig();
    let fault = RuntimeState::Latched(RuntimeStop::Fault(FaultCode(12)));
    rig.driver.control.fault_stop(FaultCode(12));
    rig.driver.control.clear_latched_stop();
    rig.driver.control.arm();
    let report = rig.run_fed(1, 20.0);
    assert_eq!(report.state, fault);
    ramp_to_rest(&mut rig, fault);
    let report = rig.run_fed(1000, 30.0);
    assert_eq!(report.state, fault, "the clear and the arm were dropped");
    assert_eq!(report.command.left, 0.0);

    // A clear and an arm in one period after that: cleared, but arming needs its own request.
    rig.driver.control.clear_latched_stop();
    rig.driver.control.arm();
    let report = rig.run_fed(100, 30.0);
    assert_eq!(report.state, RuntimeState::Disarmed);
    assert_eq!(report.command.left, 0.0);
    rig.driver.control.arm();
    let report = rig.run_fed(1000, 20.0);
    assert_eq!(report.state, RuntimeState::Running);
    assert!(report.command.left > 0.5);
}

#[test]
fn fault_stop_while_disarmed_latches_and_blocks_arming() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.run_fed(10, 20.0);
    rig.driver.control.fault_stop(FaultCode(1));
    let fault = RuntimeState::Latched(RuntimeStop::Fault(FaultCode(1)));
    assert_eq!(rig.run_fed(1, 20.0).state, fault);
    rig.driver.control.arm();
    let report = rig.run_fed(500, 20.0);
    assert_eq!(report.state, fault);
    assert_eq!(report.command.left, 0.0);
    rig.driver.control.clear_latched_stop();
    assert_eq!(rig.run_fed(1, 20.0).state, RuntimeState::Disarmed);
}

#[test]
fn a_latched_stop_keeps_its_first_reason() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.fault_stop(FaultCode(5));
    rig.run_fed(1, 0.0);
    rig.driver.control.fault_stop(FaultCode(6));
    let report = rig.run_fed(1, 0.0);
    assert_eq!(
        report.state,
        RuntimeState::Latched(RuntimeStop::Fault(FaultCode(5)))
    );
}

#[test]
fn disarm_during_a_latched_stop_keeps_it_latched() {
    let (mut rig, _) = moving_rig();
    rig.driver.control.fault_stop(FaultCode(2));
    rig.run_fed(1, 20.0);
    rig.driver.control.disarm();
    let report = rig.run_fed(1, 20.0);
    assert_eq!(
        report.state,
        RuntimeState::Latched(RuntimeStop::Fault(FaultCode(2)))
    );
}

/// A sink that takes `work` of the test's clock per call, like a slow bus write would.
#[derive(Debug)]
struct SlowSink {
    clock: ManualClock,
    work: Duration,
    calls: u64,
}

impl rollator_runtime::CycleSink for SlowSink {
    fn after_cycle(&mut self, command: &rollator_runtime::WheelCommand, now: Instant) {
        assert_eq!(command.stamp, now, "the sink gets the cycle's start time");
        self.clock.advance(self.work);
        self.calls += 1;
    }
}

#[test]
fn the_sinks_time_counts_into_execution_and_overruns() {
    let mut rig = Rig::new(CycleConfig::default());
    rig.driver.control.arm();
    rig.run_fed(1000, 20.0);
    let mut sink = SlowSink {
        clock: rig.clock.clone(),
        work: Duration::from_micros(300),
        calls: 0,
    };
    // 0.3 ms of sink work fits in the period.
    rig.feed(20.0, true, true, true);
    let outcome = rig.cycle.run(rig.scheduled, &rig.clock, &mut sink);
    assert_eq!(outcome.record.execution, Duration::from_micros(300));
    assert!(!outcome.record.overrun);
    assert_eq!(outcome.end, rig.scheduled + Duration::from_micros(300));

    // 1.5 ms does not: three in a row latch the overrun stop.
    sink.work = PERIOD * 3 / 2;
    let mut states = Vec::new();
    for _ in 0..4 {
        rig.scheduled += PERIOD;
        rig.scheduled = rig.scheduled.max(rig.clock.peek());
        rig.clock.set(rig.scheduled);
        rig.feed(20.0, true, true, true);
        let outcome = rig.cycle.run(rig.scheduled, &rig.clock, &mut sink);
        assert!(outcome.record.overrun);
        assert_eq!(outcome.record.execution, PERIOD * 3 / 2);
        states.push(outcome.record.state);
    }
    assert_eq!(sink.calls, 5);
    assert_eq!(rig.cycle.overruns(), 4);
    assert_eq!(states[2], RuntimeState::Running);
    assert_eq!(states[3], RuntimeState::Latched(RuntimeStop::Overruns));
}

/// A drive's velocity loop as the robot sees it: the wheel follows the command through a PI
/// loop (crossover 40 rad/s, integral corner at a fifth of it, as the emulated drives are
/// tuned), integrated in 0.1 ms steps over each 1 ms period.
struct PiWheel {
    speed: f64,
    integral: f64,
}

impl PiWheel {
    const CROSSOVER: f64 = 40.0;

    fn at(speed: f64) -> Self {
        Self {
            speed,
            integral: 0.0,
        }
    }

    fn follow(&mut self, command: f64) {
        let w = Self::CROSSOVER;
        for _ in 0..10 {
            let error = command - self.speed;
            self.integral += error * 1e-4;
            self.speed += (w * error + w * w / 5.0 * self.integral) * 1e-4;
        }
    }
}

/// The largest drop of `speeds` (one per millisecond) over any 20 ms, m/s^2.
fn largest_deceleration(speeds: &[f64]) -> f64 {
    speeds
        .windows(21)
        .map(|w| (w[0] - w[20]) / 0.02)
        .fold(0.0, f64::max)
}

#[test]
fn a_stop_decelerates_the_wheels_no_harder_than_the_limit_though_their_loop_lags_the_ramp() {
    let (mut rig, moving) = moving_rig();
    let start = moving.controller.applied.v;
    // The same stop on the same wheel, the command ramped plainly at 1 m/s^2.
    let mut plain = PiWheel::at(start);
    let plain_speeds: Vec<f64> = (1..=800)
        .map(|k| {
            plain.follow((start - k as f64 * 0.001).max(0.0));
            plain.speed
        })
        .collect();
    let plain_deceleration = largest_deceleration(&plain_speeds);
    assert!(
        plain_deceleration > 1.08,
        "the loop overshoots a plain ramp: {plain_deceleration}"
    );

    // The runtime's stop on that wheel, fed its measured speed as odometry.
    let mut wheel = PiWheel::at(start);
    rig.odometry = Twist::new(start, 0.0);
    rig.driver.control.fault_stop(FaultCode(3));
    let mut speeds = Vec::new();
    for _ in 0..900 {
        rig.feed(20.0, true, true, true);
        let report = rig.step();
        let commanded = rig.cycle.controller().drive().twist(report.command).v;
        wheel.follow(commanded);
        rig.odometry = Twist::new(wheel.speed, 0.0);
        speeds.push(wheel.speed);
    }
    let paced = largest_deceleration(&speeds);
    assert!(
        paced <= 1.0,
        "the paced stop decelerated the wheel at {paced} m/s^2 (plain ramp: {plain_deceleration})"
    );
    assert!(wheel.speed.abs() < 0.005, "stopped: {}", wheel.speed);
    eprintln!("largest deceleration: paced {paced:.3}, plain {plain_deceleration:.3} m/s^2");
}
