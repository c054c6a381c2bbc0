//! The paper's scenario (Sec. IV-A, Fig. 4) on the full stack: the robot program against
//! emulated drives, JR3 sensors and laser, the user standing behind the robot pushing and
//! pulling, against the model-level simulator of the same scenario and policy.
//!
//! One test runs everything (five full-stack runs, about a minute of virtual time; each test of
//! a test binary is its own process under nextest, so the runs cannot be shared between tests).

mod sim_support;

use rollator_robot::SafetyState;
use rollator_sim::PolicyChoice;
use sim_support::{assert_agrees, assert_full_stack_healthy, compare, print, scenario};

#[test]
fn the_full_stack_holds_the_band_like_the_model_and_stops_the_runaway_nominal_robot() {
    let paper = scenario("paper-fig4");
    // The nominal robot leaves the band at about 2 s and is stopped at about 3 s; what follows
    // is standstill.
    let mut nominal = paper.clone();
    nominal.duration_s = 6.0;
    let results = compare(&[
        (PolicyChoice::Nominal, nominal, "a"),
        (PolicyChoice::Classical, paper.clone(), "a"),
        (PolicyChoice::Modified, paper.clone(), "a"),
        (PolicyChoice::Smooth, paper.clone(), "a"),
        (PolicyChoice::Modified, paper.clone(), "b"),
    ]);
    print(&results);
    let [nominal, classical, modified, smooth, again] = &results[..] else {
        unreachable!()
    };

    for c in [classical, modified, smooth] {
        assert_agrees(c);
        assert_full_stack_healthy(c);
        assert_eq!(
            c.report.safety.last().map(|m| m.state),
            Some(SafetyState::Armed),
            "{}: armed to the end, no fault",
            c.policy
        );
    }

    // Unsupervised, the model-level robot drives the user's feet 1 m out of the band. The
    // robot program does not let it: the feet leave the tracker's region (1.4 m behind the
    // axle), the safety monitor latches "feet lost" and the robot comes to a controlled stop.
    assert!(nominal.model.max_violation_m > 0.5);
    let last = nominal.report.safety.last().unwrap();
    assert_eq!(
        last.state,
        SafetyState::Fault,
        "{:?}",
        nominal.report.safety
    );
    assert!(
        last.fault.as_deref().is_some_and(|f| f.contains("feet")),
        "{last:?}"
    );
    let end = nominal.record.timeline.last().unwrap();
    assert!(end.v_mps.abs() < 0.01, "stopped: {end:?}");
    // The stop from at most 0.5 m/s takes at most 0.147 m past the region's edge: the paced
    // controlled stop never decelerates harder than 1 m/s^2 and, holding its ramp while the
    // wheels catch up, averages about 0.85 m/s^2 (as in tests/sim_forward_fall.rs); measured
    // 1.56-1.58 m in all.
    assert!(
        nominal.full.max_distance_m < 1.4 + 0.5_f64.powi(2) / (2.0 * 0.85) + 0.05,
        "{:?}",
        nominal.full
    );

    // Deterministic where the clock allows: the CAN side and the world are; the pty the laser
    // crosses is the kernel's, so two runs differ by where the laser's noise sequence starts
    // (the sensor starts streaming a scan earlier or later) and the clock offset its time
    // sync finds (within a millisecond): a few hundredths of a millimetre in the distance.
    // On a heavily loaded machine the kernel may hand a scan over one scan later (8.3 ms at
    // 120 Hz; at the run's 0.4 m/s relative speed, about 3 mm in the extreme distances).
    let (a, b) = (&modified.full, &again.full);
    assert_eq!(a.switches, b.switches);
    assert!(
        (a.max_violation_m - b.max_violation_m).abs() < 5e-4,
        "{a:?} {b:?}"
    );
    assert!(
        (a.min_distance_m - b.min_distance_m).abs() < 3.5e-3,
        "{a:?} {b:?}"
    );
    assert!(
        (a.max_distance_m - b.max_distance_m).abs() < 3.5e-3,
        "{a:?} {b:?}"
    );
    assert_eq!(modified.report.cycles, again.report.cycles);
}
