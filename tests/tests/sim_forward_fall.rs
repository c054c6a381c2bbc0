//! A forward fall on the full stack: the user walks behind the robot at about 0.8 m/s,
//! stumbles at 6 s (the feet stop, the push rises to 40 N), against the model-level simulator.
//! The supervised robot keeps the feet within the band; the unsupervised one runs away and
//! the robot program stops it.

mod sim_support;

use rollator_robot::SafetyState;
use rollator_sim::PolicyChoice;
use rollator_world::TrueState;
use sim_support::{assert_agrees, assert_full_stack_healthy, compare, print, scenario};

#[test]
fn the_full_stack_holds_the_falling_user_like_the_model_and_stops_the_runaway() {
    let fall = scenario("forward-fall");
    let results = compare(&[
        (PolicyChoice::Nominal, fall.clone(), "f"),
        (PolicyChoice::Classical, fall.clone(), "f"),
        (PolicyChoice::Modified, fall.clone(), "f"),
        (PolicyChoice::Smooth, fall.clone(), "f"),
    ]);
    print(&results);
    let [nominal, classical, modified, smooth] = &results[..] else {
        unreachable!()
    };
    for c in [classical, modified, smooth] {
        assert_agrees(c);
        assert_full_stack_healthy(c);
        assert_eq!(
            c.report.safety.last().map(|m| m.state),
            Some(SafetyState::Armed),
            "{}",
            c.policy
        );
        // The fall is caught: in the last two seconds (from 2 s after the stumble) the robot
        // stays where it is, the fallen user's feet within the band (the classical policy
        // chatters on the bound, back and forth by millimetres).
        let states = c.record.timeline.states();
        let end = at_scenario_end(states, fall.duration_s);
        let two_s_before = states
            .iter()
            .rev()
            .find(|s| {
                s.scenario_t_s
                    .is_some_and(|t| t <= end.scenario_t_s.unwrap() - 2.0)
            })
            .unwrap();
        let moved = (end.pose.x - two_s_before.pose.x).hypot(end.pose.y - two_s_before.pose.y);
        assert!(
            moved < 0.02,
            "{}: moved {moved} m in the last 2 s",
            c.policy
        );
        assert!(end.distance_m() <= 0.8 + 0.005, "{}: {end:?}", c.policy);
    }

    // Unsupervised the model's robot runs away from the fallen user (5 m out of the band).
    // The program stops it once the feet leave the tracker's region.
    assert!(nominal.model.max_violation_m > 4.0, "{:?}", nominal.model);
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
    let end = at_scenario_end(nominal.record.timeline.states(), fall.duration_s);
    assert!(end.v_mps.abs() < 0.01, "the robot stopped: {end:?}");
    // From at most 1.5 m/s at the stop deceleration (1 m/s^2): 1.125 m past the region's edge,
    // if the wheels followed the ramp. The ramp waits while the drives' velocity loops catch up
    // with it (`rollator_control::pacing`: the robot never decelerates harder than 1 m/s^2), so
    // the paced stop averages less: about 0.85 m/s^2 here (255 ms of waiting in a 1.45 m/s
    // stop), 1.32 m.
    assert!(
        nominal.full.max_distance_m < 1.4 + 1.5 * 1.5 / (2.0 * 0.85) + 0.1,
        "{:?}",
        nominal.full
    );
    assert!(nominal.full.max_distance_m < nominal.model.max_distance_m);
}

/// The world's state at the scenario's end: after it the program shuts down and disables the
/// drives (their brakes then hold the robot).
fn at_scenario_end(states: &[TrueState], duration_s: f64) -> &TrueState {
    states
        .iter()
        .rev()
        .find(|s| s.scenario_t_s.is_some_and(|t| t <= duration_s))
        .expect("the world ran through the scenario")
}
