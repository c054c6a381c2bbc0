//! Tracker configuration, with defaults for a rear laser looking backwards at the user's shins.

use serde::{Deserialize, Serialize};

use crate::FeetTrackingError;

/// Pose of the laser in the robot frame (x forward, y left, yaw counter-clockwise from x).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaserPose {
    /// Position along x, metres.
    pub x_m: f64,
    /// Position along y, metres.
    pub y_m: f64,
    /// Direction of the laser's 0 angle, radians (`PI` = looking backwards).
    pub yaw_rad: f64,
}

impl Default for LaserPose {
    fn default() -> Self {
        Self {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: std::f64::consts::PI,
        }
    }
}

/// Axis-aligned region of the robot frame where the user's legs may be.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    /// Smallest x, metres.
    pub x_min_m: f64,
    /// Largest x, metres.
    pub x_max_m: f64,
    /// Smallest y, metres.
    pub y_min_m: f64,
    /// Largest y, metres.
    pub y_max_m: f64,
}

impl Region {
    /// Whether `(x, y)` lies inside (borders included).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x_min_m..=self.x_max_m).contains(&x) && (self.y_min_m..=self.y_max_m).contains(&y)
    }
}

/// Everything the [`FeetTracker`](crate::FeetTracker) can be tuned with.
///
/// Defaults: segmentation and pairing limits in the range of the published leg detectors
/// (wg-perception `leg_detector`: 0.06 m gaps, legs < 1.0 m apart; `leg_tracker`: 0.13 m gaps,
/// legs < 0.8 m apart; the walker detector of the Cifuentes group: 0.2 m range jumps, 0.4 m
/// tracking gate), a shin radius of 0.055 m as the fit's prior, legs of 35-90 mm radius and
/// axis ratio up to 1.3 accepted (up to 0.21 m wide: two 55 mm legs touching are wider, and
/// are split), and a URG-04LX noise level of 10 mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeetTrackerConfig {
    /// Where the laser sits on the robot.
    pub laser: LaserPose,
    /// Readings below this range are invalid (DMIN; SCIP error codes live below it), metres.
    pub min_range_m: f64,
    /// Readings above this range are invalid (DMAX), metres.
    pub max_range_m: f64,
    /// A new segment starts where neighbouring points are farther apart than this, metres.
    pub segment_jump_m: f64,
    /// A new segment starts after more than this many consecutive invalid readings.
    pub segment_max_missing_points: usize,
    /// Fewest points a leg segment may have.
    pub leg_min_points: usize,
    /// Narrowest leg segment (first to last point), metres. A leg in full view shows about its
    /// diameter; much shorter arcs are too flat to tell from a piece of wall.
    pub leg_min_width_m: f64,
    /// Widest leg segment (first to last point), metres.
    pub leg_max_width_m: f64,
    /// Expected leg radius at scan height, metres.
    pub leg_radius_m: f64,
    /// Spread of real leg radii around `leg_radius_m` (how strongly the prior holds), metres.
    pub leg_radius_sd_m: f64,
    /// Fitted radii outside `leg_radius_m +- leg_radius_tolerance_m` are not legs, metres. The
    /// curvature of an elliptical leg's visible side ranges over half to twice its mean radius,
    /// hence the wide default.
    pub leg_radius_tolerance_m: f64,
    /// Fits whose RMS residual exceeds this are not legs (walls, clutter), metres.
    pub leg_fit_max_rms_m: f64,
    /// How far a leg's depth (along the line of sight) may differ from its half-width (a round
    /// leg), one standard deviation, metres: the prior of each scan's shape fit.
    pub leg_depth_sd_m: f64,
    /// Weight of each scan in a tracked leg's learnt shape (curvature and width of its visible
    /// side, fading averages; the first scans are averaged evenly).
    pub leg_shape_smoothing: f64,
    /// Standard deviation of one range reading, metres (URG-04LX: 10 mm below 1 m).
    pub range_noise_sd_m: f64,
    /// Region of the robot frame where the user's legs are searched for.
    pub region_of_interest: Region,
    /// Where the feet midpoint is expected when a track starts (closest pair wins), metres.
    pub nominal_midpoint_m: [f64; 2],
    /// Closest two leg centres may be to form a user, metres.
    pub pair_min_separation_m: f64,
    /// Farthest two leg centres may be to form a user, metres.
    pub pair_max_separation_m: f64,
    /// Largest sideways (y) distance between the two legs of a user, metres.
    pub pair_max_lateral_separation_m: f64,
    /// A detected leg farther than this from a tracked leg's prediction is not that leg, metres.
    pub leg_gate_m: f64,
    /// A hidden leg is picked up again by pairing with the seen one only within this distance
    /// of its (coasted) prediction, metres.
    pub leg_recovery_gate_m: f64,
    /// Squared Mahalanobis distance beyond which a midpoint measurement is rejected
    /// (13.8 = 99.9 % for two degrees of freedom).
    pub midpoint_gate_chi2: f64,
    /// Standard deviation of a fitted leg centre, metres.
    pub leg_measurement_sd_m: f64,
    /// White-acceleration spectral density of each leg, m^2/s^3 (swinging legs accelerate hard).
    pub leg_process_noise: f64,
    /// A hidden leg's velocity decays with this time constant, seconds (a swing lasts ~0.4 s).
    pub leg_velocity_time_constant_s: f64,
    /// White-acceleration spectral density of the feet midpoint, m^2/s^3.
    pub midpoint_process_noise: f64,
    /// Report loss after this long without any leg detection, seconds.
    pub lost_after_s: f64,
    /// Report loss after this many consecutive scans without any leg detection.
    pub lost_after_scans: u32,
    /// Report loss after this long with only one of the two legs detected, seconds.
    pub lost_after_one_leg_s: f64,
    /// Midpoint position standard deviation at which confidence reaches 0, metres.
    pub zero_confidence_sd_m: f64,
}

impl Default for FeetTrackerConfig {
    fn default() -> Self {
        Self {
            laser: LaserPose::default(),
            min_range_m: 0.020,
            max_range_m: 5.600,
            segment_jump_m: 0.08,
            segment_max_missing_points: 2,
            leg_min_points: 4,
            leg_min_width_m: 0.05,
            leg_max_width_m: 0.21,
            leg_radius_m: 0.055,
            leg_radius_sd_m: 0.01,
            leg_radius_tolerance_m: 0.15,
            leg_fit_max_rms_m: 0.03,
            leg_depth_sd_m: 0.04,
            leg_shape_smoothing: 0.02,
            range_noise_sd_m: 0.010,
            region_of_interest: Region {
                x_min_m: -1.4,
                x_max_m: -0.05,
                y_min_m: -0.6,
                y_max_m: 0.6,
            },
            nominal_midpoint_m: [-0.5, 0.0],
            pair_min_separation_m: 0.08,
            pair_max_separation_m: 0.8,
            pair_max_lateral_separation_m: 0.45,
            leg_gate_m: 0.35,
            leg_recovery_gate_m: 0.6,
            midpoint_gate_chi2: 13.8,
            leg_measurement_sd_m: 0.01,
            leg_process_noise: 20.0,
            leg_velocity_time_constant_s: 0.1,
            midpoint_process_noise: 3.0,
            lost_after_s: 0.3,
            lost_after_scans: 3,
            lost_after_one_leg_s: 1.0,
            zero_confidence_sd_m: 0.15,
        }
    }
}

impl FeetTrackerConfig {
    /// The defaults adapted to a laser's range limits (DMIN/DMAX) and per-reading noise: the
    /// segmentation jump, the fit residual limit and the leg measurement spread grow with the
    /// noise so that a leg's noisy arc is neither split nor refused.
    pub fn for_laser(min_range_m: f64, max_range_m: f64, range_noise_sd_m: f64) -> Self {
        let defaults = Self::default();
        Self {
            min_range_m,
            max_range_m,
            range_noise_sd_m,
            // Neighbouring readings on one leg differ by sqrt(2) sigma of noise; a break at
            // 4 of those splits a leg in fewer than 1 in 10^4 pairs.
            segment_jump_m: defaults
                .segment_jump_m
                .max(4.0 * 2f64.sqrt() * range_noise_sd_m),
            leg_fit_max_rms_m: defaults.leg_fit_max_rms_m.max(2.0 * range_noise_sd_m),
            leg_measurement_sd_m: defaults.leg_measurement_sd_m.max(0.5 * range_noise_sd_m),
            ..defaults
        }
    }

    /// Checks every field; the error names the first offending one.
    pub fn validate(&self) -> Result<(), FeetTrackingError> {
        let bad =
            |key: &'static str, reason: String| Err(FeetTrackingError::Config { key, reason });
        let positive = [
            ("segment_jump_m", self.segment_jump_m),
            ("leg_max_width_m", self.leg_max_width_m),
            ("leg_radius_m", self.leg_radius_m),
            ("leg_radius_sd_m", self.leg_radius_sd_m),
            ("leg_radius_tolerance_m", self.leg_radius_tolerance_m),
            ("leg_fit_max_rms_m", self.leg_fit_max_rms_m),
            ("leg_shape_smoothing", self.leg_shape_smoothing),
            ("leg_depth_sd_m", self.leg_depth_sd_m),
            ("range_noise_sd_m", self.range_noise_sd_m),
            ("pair_max_separation_m", self.pair_max_separation_m),
            ("leg_gate_m", self.leg_gate_m),
            ("leg_recovery_gate_m", self.leg_recovery_gate_m),
            (
                "pair_max_lateral_separation_m",
                self.pair_max_lateral_separation_m,
            ),
            ("midpoint_gate_chi2", self.midpoint_gate_chi2),
            ("leg_measurement_sd_m", self.leg_measurement_sd_m),
            ("leg_process_noise", self.leg_process_noise),
            (
                "leg_velocity_time_constant_s",
                self.leg_velocity_time_constant_s,
            ),
            ("midpoint_process_noise", self.midpoint_process_noise),
            ("lost_after_s", self.lost_after_s),
            ("lost_after_one_leg_s", self.lost_after_one_leg_s),
            ("zero_confidence_sd_m", self.zero_confidence_sd_m),
            ("max_range_m", self.max_range_m),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return bad(key, format!("{value} must be a positive number"));
            }
        }
        let non_negative = [
            ("min_range_m", self.min_range_m),
            ("leg_min_width_m", self.leg_min_width_m),
            ("pair_min_separation_m", self.pair_min_separation_m),
        ];
        for (key, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return bad(key, format!("{value} must be a non-negative number"));
            }
        }
        for (key, value) in [
            ("laser.x_m", self.laser.x_m),
            ("laser.y_m", self.laser.y_m),
            ("laser.yaw_rad", self.laser.yaw_rad),
            ("nominal_midpoint_m[0]", self.nominal_midpoint_m[0]),
            ("nominal_midpoint_m[1]", self.nominal_midpoint_m[1]),
        ] {
            if !value.is_finite() {
                return bad(key, format!("{value} is not a finite number"));
            }
        }
        if self.max_range_m <= self.min_range_m {
            return bad(
                "max_range_m",
                format!(
                    "{} must exceed min_range_m {}",
                    self.max_range_m, self.min_range_m
                ),
            );
        }
        if self.leg_min_points < 3 {
            return bad(
                "leg_min_points",
                format!(
                    "{} is too few to fit a circle (at least 3)",
                    self.leg_min_points
                ),
            );
        }
        if self.leg_max_width_m <= self.leg_min_width_m {
            return bad(
                "leg_max_width_m",
                format!(
                    "{} must exceed leg_min_width_m {}",
                    self.leg_max_width_m, self.leg_min_width_m
                ),
            );
        }
        if self.pair_max_separation_m <= self.pair_min_separation_m {
            return bad(
                "pair_max_separation_m",
                format!(
                    "{} must exceed pair_min_separation_m {}",
                    self.pair_max_separation_m, self.pair_min_separation_m
                ),
            );
        }
        if self.lost_after_scans == 0 {
            return bad("lost_after_scans", "must be at least 1".to_owned());
        }
        let roi = &self.region_of_interest;
        let finite = [roi.x_min_m, roi.x_max_m, roi.y_min_m, roi.y_max_m]
            .iter()
            .all(|v| v.is_finite());
        if !finite || roi.x_max_m <= roi.x_min_m || roi.y_max_m <= roi.y_min_m {
            return bad(
                "region_of_interest",
                format!("{roi:?} must be finite with max above min on both axes"),
            );
        }
        Ok(())
    }
}
