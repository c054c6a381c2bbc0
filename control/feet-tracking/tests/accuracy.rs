//! Midpoint accuracy on emulated URG-04LX scans with the sensor's specified noise.

mod support;

use rollator_feet_tracking::TrackStatus;
use rollator_laser_emulator::render::{LegSection, RangeNoise, ScanGeometry, WalkingUser};
use support::{
    config_for, rear_laser, run_standing, run_standing_apart, run_standing_legs, run_walking,
    run_walking_with, standing_separation,
};

/// Palleja et al. 2009 (Sensors 9:9133) report a static leg-position error below 10 mm for a
/// circle fit at ground level with a laser of this class; that is the bar for a standing user.
const STANDING_MEAN_ERROR_M: f64 = 0.010;
/// One reading is within +-10 mm (1 sigma) below 1 m; a midpoint off by three sigmas of a
/// single reading is a fit failure, not noise.
const STANDING_MAX_ERROR_M: f64 = 0.030;
/// Palleja et al. report about 11 mm for a moving leg.
const WALKING_MEAN_ERROR_M: f64 = 0.011;

fn urg() -> rollator_laser_emulator::render::LaserSetup {
    rear_laser(ScanGeometry::urg_04lx(), RangeNoise::URG_04LX)
}

#[test]
fn standing_user_midpoint_is_within_10_mm_on_average_at_0_3_0_5_and_0_8_m() {
    for (seed, distance) in [0.3, 0.5, 0.8].into_iter().enumerate() {
        let figures = run_standing(urg(), distance, 100, seed as u64);
        assert_eq!(figures.without_midpoint, 0, "{distance} m: {figures:?}");
        assert_eq!(figures.coasting, 0, "{distance} m: a leg was missed");
        let (mean, max) = (figures.mean_error_m(), figures.max_error_m());
        assert!(
            mean <= STANDING_MEAN_ERROR_M,
            "{distance} m: mean error {mean} m"
        );
        assert!(
            max <= STANDING_MAX_ERROR_M,
            "{distance} m: max error {max} m"
        );
    }
}

#[test]
fn standing_with_the_legs_touching_is_tracked_as_well() {
    // Feet together: the two shins touch (55 mm radius each, 110 mm between centres), so
    // the scan shows one segment that must be split at the notch between the two arcs.
    let figures = run_standing_apart(urg(), 0.5, 0.11, 100, 31);
    assert_eq!(figures.without_midpoint, 0, "{figures:?}");
    assert!(
        figures.coasting_share() < 0.05,
        "coasting {}",
        figures.coasting_share()
    );
    let mean = figures.mean_error_m();
    assert!(mean <= STANDING_MEAN_ERROR_M, "mean error {mean} m");
}

#[test]
fn utm_30lx_at_its_specified_30_mm_stays_within_the_same_bar() {
    // Taking the UTM-30LX's +-30 mm accuracy as the noise sigma is pessimistic (it includes
    // systematic errors), which makes it a good stress test of the fit.
    let laser = rear_laser(ScanGeometry::utm_30lx(), RangeNoise::UTM_30LX);
    let figures = run_standing(laser, 0.5, 100, 21);
    assert_eq!(
        figures.without_midpoint + figures.coasting,
        0,
        "{figures:?}"
    );
    let mean = figures.mean_error_m();
    assert!(mean <= STANDING_MEAN_ERROR_M, "mean error {mean} m");
}

#[test]
fn walking_user_is_tracked_through_half_a_minute_of_gait_without_loss() {
    // 300 scans = 30 s at 10 Hz, 24 gait cycles, the swinging leg at up to 2.3 m/s relative
    // to the robot, rendered per ray time.
    let figures = run_walking(urg(), WalkingUser::typical(), 300, 11);
    assert_eq!(figures.without_midpoint, 0, "{figures:?}");
    assert!(
        figures.coasting_share() < 0.02,
        "coasting {}",
        figures.coasting_share()
    );
    let mean = figures.mean_error_m();
    assert!(mean <= WALKING_MEAN_ERROR_M, "mean error {mean} m");
}

#[test]
fn a_leg_hidden_while_swinging_is_found_again_when_it_reappears() {
    // Brisk steps so close to the rollator that the swinging foot leaves the region of
    // interest once per step (a region that ends 0.1 m behind the laser, as on a robot whose
    // frame is seen nearer than that): the tracker coasts that leg and must pick it up again
    // instead of extrapolating it away and losing the user.
    let user = WalkingUser {
        speed_mps: 1.2,
        step_length_m: 0.7,
        ..WalkingUser::typical()
    };
    let laser = urg();
    let mut config = config_for(&laser);
    config.region_of_interest.x_max_m = -0.1;
    let figures = run_walking_with(laser, config, user, 300, 12);
    assert_eq!(figures.without_midpoint, 0, "the user was lost");
    let coasting = figures.coasting_share();
    assert!(
        coasting > 0.05,
        "the scenario must hide a leg now and then: {coasting}"
    );
    // Every coasting episode ends within three scans (the foot is out of view for at most
    // 0.2 s per step here), and once both legs are seen again the midpoint is as good as in
    // ordinary walking.
    let mut run = 0;
    for (k, (status, error)) in figures.per_scan.iter().enumerate() {
        if *status == TrackStatus::Coasting {
            run += 1;
            assert!(run <= 3, "scan {k}: coasting for {run} scans");
        } else {
            run = 0;
        }
        let settled = k >= 2
            && figures.per_scan[k - 2..=k]
                .iter()
                .all(|(s, _)| *s == TrackStatus::Tracking);
        if settled {
            let error = error.expect("tracking has a midpoint");
            assert!(
                error < 0.03,
                "scan {k}: error {error} m two scans after reacquiring"
            );
        }
    }
}

#[test]
fn thin_and_thick_round_legs_are_placed_by_their_own_size() {
    // Ankles of 35 mm and wide trousers of 90 mm radius, far from the 55 mm a circle fit with
    // a fixed radius assumes (which put their centres 8-35 mm off). Measured over 100 scans:
    // mean 1.3-6.0 mm, max under 10 mm.
    for (seed, radius) in [0.035, 0.09].into_iter().enumerate() {
        for distance in [0.3, 0.8] {
            let figures = run_standing_legs(
                urg(),
                distance,
                standing_separation(radius),
                [LegSection::circle(radius); 2],
                100,
                seed as u64,
            );
            assert_eq!(figures.without_midpoint, 0, "{radius} m at {distance} m");
            let (mean, max) = (figures.mean_error_m(), figures.max_error_m());
            assert!(mean <= 0.005, "{radius} m at {distance} m: mean {mean}");
            assert!(max <= 0.015, "{radius} m at {distance} m: max {max}");
        }
        let user = WalkingUser {
            left_leg: LegSection::circle(radius),
            right_leg: LegSection::circle(radius),
            step_width_m: standing_separation(radius),
            ..WalkingUser::typical()
        };
        let figures = run_walking(urg(), user, 300, 7);
        assert_eq!(figures.without_midpoint, 0);
        assert!(
            figures.mean_error_m() <= 0.010,
            "{radius} m walking: {figures:?}"
        );
    }
}

#[test]
fn elliptical_legs_are_placed_by_their_learnt_depth() {
    // Shins 1.3 times deeper than wide, or wider than deep: a fixed-radius circle fit put the
    // midpoint 14-16 mm off (the depth behind the visible side differs from its curvature);
    // learning each leg's depth and width brings it to a few millimetres (the table in
    // docs/simulation.md: 5.0 and 5.8 mm mean standing at 0.5 m, 5.4 and 5.0 mm walking).
    for orientation in [0.0, std::f64::consts::FRAC_PI_2] {
        let section = LegSection::ellipse(0.055, 1.3, orientation);
        let figures =
            run_standing_legs(urg(), 0.5, standing_separation(0.055), [section; 2], 100, 4);
        assert_eq!(figures.without_midpoint, 0);
        let mean = figures.mean_error_m();
        assert!(mean <= 0.008, "orientation {orientation}: mean {mean}");
        let user = WalkingUser {
            left_leg: section,
            right_leg: section,
            ..WalkingUser::typical()
        };
        let figures = run_walking(urg(), user, 300, 9);
        assert_eq!(figures.without_midpoint, 0);
        assert!(
            figures.mean_error_m() <= 0.010,
            "orientation {orientation} walking: {figures:?}"
        );
    }
}

/// The supervisor holds the feet on `d_min` (0.1 m) in the paper's scenario: a tracker that is
/// accurate only over the standing goal's 0.3-0.8 m moves the band where it matters most (a
/// shape estimator that placed such a user 10-20 mm too far let the full stack sit 16 mm inside
/// `d_min` for seconds). At 0.1 m the front of the legs is 45 mm from the laser, and the leg
/// centres are 50 mm inside the tracker's region (`region.x_max_m` = -0.05: the robot's
/// configuration holds it 50 mm inside `d_min`).
#[test]
fn a_user_on_the_near_edge_of_the_band_is_placed_as_accurately_as_farther_away() {
    for (seed, distance) in [0.1, 0.12, 0.15, 0.2].into_iter().enumerate() {
        let figures = run_standing(urg(), distance, 100, 10 + seed as u64);
        assert_eq!(figures.without_midpoint, 0, "{distance} m: {figures:?}");
        assert_eq!(figures.coasting, 0, "{distance} m: a leg was missed");
        let (mean, max) = (figures.mean_error_m(), figures.max_error_m());
        eprintln!("{distance} m: mean {mean:.4} max {max:.4}");
        assert!(mean <= 0.005, "{distance} m: mean error {mean} m");
        assert!(max <= 0.015, "{distance} m: max error {max} m");
    }
}
