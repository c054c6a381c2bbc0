//! The per-scan tracker: detection, pairing, association, Kalman filtering, loss.

use crate::FeetTrackingError;
use crate::config::FeetTrackerConfig;
use crate::detect::{self, LegDetection, Point};
use crate::kalman::PlanarFilter;
use crate::scan::{Angles, ScanView};
use crate::shape::{self, LearntShape, Sight};

/// Initial velocity variance of a new track, (m/s)^2: a user may already be walking.
const INITIAL_VELOCITY_VARIANCE: f64 = 1.0;

/// What the tracker knows about the user after a scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TrackStatus {
    /// No user has been found yet.
    Searching,
    /// Both legs were found in this scan and the midpoint was updated from them.
    Tracking,
    /// One or no leg was found in this scan; the midpoint comes from the tracked legs and the
    /// filter's prediction. Reported until a loss limit is reached.
    Coasting,
    /// The track was lost (too long without legs, or with one leg only) and not re-acquired:
    /// there is no midpoint. A safety supervisor should treat this as "user not found".
    Lost,
}

/// The feet midpoint `(x_h, y_h)` of eq. (18) in the robot frame, with its velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeetMidpoint {
    /// x of the midpoint, metres (negative: behind the robot).
    pub x_m: f64,
    /// y of the midpoint, metres.
    pub y_m: f64,
    /// Velocity along x in the robot frame, m/s.
    pub vx_mps: f64,
    /// Velocity along y in the robot frame, m/s.
    pub vy_mps: f64,
    /// Distance from the robot frame's origin, `d` of eq. (18), metres.
    pub distance_m: f64,
    /// Standard deviation of the midpoint position (per axis), metres.
    pub position_sd_m: f64,
}

/// One of the user's two tracked legs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedLeg {
    /// Filtered centre x in the robot frame, metres.
    pub x_m: f64,
    /// Filtered centre y in the robot frame, metres.
    pub y_m: f64,
    /// Whether this scan contained a detection of it (otherwise it is coasting).
    pub detected: bool,
}

/// The tracker's answer to one scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeetEstimate {
    /// The scan's time, seconds.
    pub time_s: f64,
    /// Track state.
    pub status: TrackStatus,
    /// The feet midpoint; `None` while searching or lost.
    pub midpoint: Option<FeetMidpoint>,
    /// The left (larger y) leg, if tracked.
    pub left_leg: Option<TrackedLeg>,
    /// The right (smaller y) leg, if tracked.
    pub right_leg: Option<TrackedLeg>,
    /// Leg-shaped segments found inside the region of interest in this scan.
    pub legs_in_scan: usize,
    /// How many of them were matched to the user's legs (0, 1 or 2).
    pub legs_matched: usize,
    /// 1 for a midpoint known to a few millimetres, falling linearly with the midpoint's
    /// standard deviation to 0 at `zero_confidence_sd_m`; 0 without a midpoint.
    pub confidence: f64,
}

#[derive(Debug, Clone, Copy)]
struct Track {
    left: PlanarFilter,
    right: PlanarFilter,
    left_shape: LearntShape,
    right_shape: LearntShape,
    midpoint: PlanarFilter,
    last_any_leg_s: f64,
    last_both_legs_s: f64,
    missed_scans: u32,
}

/// Which detections were matched to the left and right legs.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Association {
    left: Option<usize>,
    right: Option<usize>,
}

/// Finds the user's two legs in each scan and tracks their midpoint.
///
/// Owns its scratch buffers: after the first scans have grown them to the scan size,
/// [`update`](Self::update) does not allocate. Build it once with a validated configuration
/// and feed it every scan in time order.
#[derive(Debug, Clone)]
pub struct FeetTracker {
    config: FeetTrackerConfig,
    points: Vec<Point>,
    segments: Vec<std::ops::Range<usize>>,
    detections: Vec<LegDetection>,
    track: Option<Track>,
    last_time_s: Option<f64>,
    ever_acquired: bool,
}

impl FeetTracker {
    /// A tracker for scans of up to `max_readings` readings (larger scans work too, but grow
    /// the buffers once). Fails on an invalid configuration, naming the key.
    pub fn new(config: FeetTrackerConfig, max_readings: usize) -> Result<Self, FeetTrackingError> {
        config.validate()?;
        Ok(Self {
            config,
            points: Vec::with_capacity(max_readings),
            segments: Vec::with_capacity(max_readings / 2 + 1),
            detections: Vec::with_capacity(max_readings / 2 + 1),
            track: None,
            last_time_s: None,
            ever_acquired: false,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &FeetTrackerConfig {
        &self.config
    }

    /// The leg detections of the last scan (inside the region of interest).
    pub fn detections(&self) -> &[LegDetection] {
        &self.detections
    }

    /// Forgets the user (e.g. after the rollator was parked); the next scan searches afresh.
    pub fn reset(&mut self) {
        self.track = None;
        self.last_time_s = None;
        self.ever_acquired = false;
    }

    /// Processes one scan. Scans must come in strictly increasing time order.
    pub fn update(&mut self, scan: &ScanView<'_>) -> Result<FeetEstimate, FeetTrackingError> {
        if !scan.time_s.is_finite() {
            return Err(FeetTrackingError::BadTime {
                time_s: scan.time_s,
                previous_s: self.last_time_s,
            });
        }
        if let Some(previous) = self.last_time_s
            && scan.time_s <= previous
        {
            return Err(FeetTrackingError::BadTime {
                time_s: scan.time_s,
                previous_s: Some(previous),
            });
        }
        if let Angles::PerReading(angles) = scan.angles
            && angles.len() != scan.ranges.len()
        {
            return Err(FeetTrackingError::ScanShape {
                ranges: scan.ranges.len(),
                angles: angles.len(),
            });
        }
        let dt = self.last_time_s.map(|previous| scan.time_s - previous);
        self.last_time_s = Some(scan.time_s);

        detect::scan_to_points(scan, &self.config, &mut self.points);
        detect::segment(&self.points, &self.config, &mut self.segments);
        detect::detect_legs(
            &self.points,
            &self.segments,
            &self.config,
            &mut self.detections,
        );

        // A prediction across a gap longer than the loss time is not worth keeping: start over.
        let mut lost_now = false;
        if let (Some(_), Some(dt)) = (self.track, dt)
            && dt > self.config.lost_after_s
        {
            self.track = None;
            lost_now = true;
        }

        let Some(mut track) = self.track else {
            return Ok(self.acquire(scan.time_s, lost_now));
        };
        let dt = dt.unwrap_or(0.0);
        let config = &self.config;
        let leg_r = config.leg_measurement_sd_m * config.leg_measurement_sd_m;
        track
            .left
            .predict(dt, config.leg_process_noise, f64::INFINITY);
        track
            .right
            .predict(dt, config.leg_process_noise, f64::INFINITY);
        track
            .midpoint
            .predict(dt, config.midpoint_process_noise, f64::INFINITY);

        // Legs stay where legs can be: a prediction never passes through the rollator.
        let roi = &config.region_of_interest;
        let (x_range, y_range) = ((roi.x_min_m, roi.x_max_m), (roi.y_min_m, roi.y_max_m));
        track.left.clamp_position(x_range, y_range);
        track.right.clamp_position(x_range, y_range);

        let mut association = self.associate(&track);
        self.recover_hidden_leg(&mut track, &mut association);
        // Learn each matched leg's shape, then fit its centre with that shape.
        let left_centre = association
            .left
            .map(|i| self.leg_centre(i, &mut track.left_shape));
        let right_centre = association
            .right
            .map(|i| self.leg_centre(i, &mut track.right_shape));
        let config = &self.config;
        let measurement = |association: &Association| -> Option<([f64; 2], f64)> {
            let position = |index: usize| {
                if Some(index) == association.left {
                    left_centre.unwrap_or_default()
                } else {
                    right_centre.unwrap_or_default()
                }
            };
            match (association.left, association.right) {
                (Some(l), Some(r)) => {
                    let (a, b) = (position(l), position(r));
                    Some(([(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0], leg_r / 2.0))
                }
                (Some(seen), None) | (None, Some(seen)) => {
                    let hidden = if association.left.is_some() {
                        &track.right
                    } else {
                        &track.left
                    };
                    let (a, b) = (position(seen), hidden.position());
                    let variance = (leg_r + hidden.position_variance()) / 4.0;
                    Some(([(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0], variance))
                }
                (None, None) => None,
            }
        };
        let mut midpoint_measurement = measurement(&association);
        if let Some((measured, variance)) = midpoint_measurement
            && track.midpoint.mahalanobis_squared(measured, variance) > config.midpoint_gate_chi2
        {
            // An implausible jump of the midpoint: most likely a wrong leg; treat as unseen.
            association = Association {
                left: None,
                right: None,
            };
            midpoint_measurement = None;
        }
        if let (Some(_), Some(centre)) = (association.left, left_centre) {
            track.left.update(centre, leg_r);
        }
        if let (Some(_), Some(centre)) = (association.right, right_centre) {
            track.right.update(centre, leg_r);
        }
        if let Some((measured, variance)) = midpoint_measurement {
            track.midpoint.update(measured, variance);
        }
        // A hidden leg is assumed to slow down: a swinging leg's speed lasts a fraction of a
        // step, and extrapolating it would carry the coasted leg away from the user.
        let keep = (-dt / config.leg_velocity_time_constant_s).exp();
        for (matched, leg) in [
            (association.left, &mut track.left),
            (association.right, &mut track.right),
        ] {
            if matched.is_none() {
                leg.damp_velocity(keep);
            }
        }

        let matched =
            usize::from(association.left.is_some()) + usize::from(association.right.is_some());
        let now = scan.time_s;
        if matched == 0 {
            track.missed_scans += 1;
        } else {
            track.missed_scans = 0;
            track.last_any_leg_s = now;
        }
        if matched == 2 {
            track.last_both_legs_s = now;
        }
        // Loss follows the configured limits only, so that a supervisor knows exactly how long
        // a prediction may stand in for a measurement; the confidence shows the growing doubt.
        let lost = track.missed_scans >= config.lost_after_scans
            || now - track.last_any_leg_s >= config.lost_after_s
            || now - track.last_both_legs_s >= config.lost_after_one_leg_s;
        if lost {
            self.track = None;
            return Ok(self.estimate_without_track(now, true, matched));
        }
        self.track = Some(track);
        let status = if matched == 2 {
            TrackStatus::Tracking
        } else {
            TrackStatus::Coasting
        };
        Ok(self.estimate(now, &track, status, association, matched))
    }

    /// The centre of detection `index` as a leg of the learnt `shape`, after learning from it
    /// (when the leg was seen whole). Falls back to the circle fit's centre.
    fn leg_centre(&self, index: usize, shape: &mut LearntShape) -> [f64; 2] {
        let config = &self.config;
        let leg = &self.detections[index];
        let points = &self.points[leg.first_point..leg.first_point + leg.points];
        let sight = Sight::towards([config.laser.x_m, config.laser.y_m], [leg.x_m, leg.y_m]);
        if config.range_noise_sd_m > shape::MAX_RANGE_NOISE_M {
            // Too noisy to tell a leg's depth from its visible side: the circle fit's centre.
            return [leg.x_m, leg.y_m];
        }
        let roundness = (config.range_noise_sd_m / config.leg_depth_sd_m).powi(2);
        if !leg.occluded
            && let Some(section) = shape::fit_section(points, &sight, roundness)
        {
            shape.learn(&section, config.leg_shape_smoothing);
        }
        // With an edge hidden the silhouette is not the leg's: keep the circle's line of sight
        // (across = 0) for the centre.
        let across = leg.occluded.then_some(0.0);
        shape::fit_centre(points, &sight, shape, across).unwrap_or([leg.x_m, leg.y_m])
    }

    /// Best assignment of detections to the predicted legs (global nearest neighbour with a
    /// penalty of one gate for each leg left unmatched).
    fn associate(&self, track: &Track) -> Association {
        let gate = self.config.leg_gate_m;
        let miss_cost = gate * gate;
        let distance_squared = |leg: &LegDetection, filter: &PlanarFilter| {
            let [x, y] = filter.position();
            (leg.x_m - x).powi(2) + (leg.y_m - y).powi(2)
        };
        let cost_to = |index: Option<usize>, filter: &PlanarFilter| match index {
            None => Some(miss_cost),
            Some(i) => {
                let d = distance_squared(&self.detections[i], filter);
                (d <= miss_cost).then_some(d)
            }
        };
        let mut best = Association {
            left: None,
            right: None,
        };
        let mut best_cost = 2.0 * miss_cost;
        let count = self.detections.len();
        let options = || std::iter::once(None).chain((0..count).map(Some));
        for left in options() {
            let Some(left_cost) = cost_to(left, &track.left) else {
                continue;
            };
            for right in options() {
                if left.is_some() && left == right {
                    continue;
                }
                let Some(right_cost) = cost_to(right, &track.right) else {
                    continue;
                };
                if let (Some(l), Some(r)) = (left, right) {
                    let (a, b) = (&self.detections[l], &self.detections[r]);
                    let separation = (a.x_m - b.x_m).hypot(a.y_m - b.y_m);
                    // Walking behind a rollator, the legs do not cross sideways: a swap of
                    // left and right is a wrong assignment, however close the distances.
                    if separation > self.config.pair_max_separation_m
                        || (a.y_m - b.y_m).abs() > self.config.pair_max_lateral_separation_m
                        || a.y_m <= b.y_m
                    {
                        continue;
                    }
                }
                let cost = left_cost + right_cost;
                if cost < best_cost {
                    best_cost = cost;
                    best = Association { left, right };
                }
            }
        }
        best
    }

    /// With one leg matched and the other not, takes an unmatched detection that pairs with the
    /// matched leg (separation within limits, on the hidden leg's side, within the recovery
    /// gate of its prediction) as the hidden leg, nearest its prediction first, and restarts that leg's filter there. Without it, a leg
    /// hidden while swinging fast is predicted out of its gate and never found again.
    fn recover_hidden_leg(&self, track: &mut Track, association: &mut Association) {
        let (seen, hidden_is_left) = match (association.left, association.right) {
            (Some(seen), None) => (seen, false),
            (None, Some(seen)) => (seen, true),
            _ => return,
        };
        let config = &self.config;
        let anchor = &self.detections[seen];
        let hidden = if hidden_is_left {
            &track.left
        } else {
            &track.right
        };
        let [px, py] = hidden.position();
        let mut best: Option<(f64, usize)> = None;
        for (index, candidate) in self.detections.iter().enumerate() {
            if index == seen {
                continue;
            }
            let separation = (candidate.x_m - anchor.x_m).hypot(candidate.y_m - anchor.y_m);
            let right_side = if hidden_is_left {
                candidate.y_m > anchor.y_m
            } else {
                candidate.y_m < anchor.y_m
            };
            let distance = (candidate.x_m - px).hypot(candidate.y_m - py);
            if !right_side
                || separation < config.pair_min_separation_m
                || separation > config.pair_max_separation_m
                || (candidate.y_m - anchor.y_m).abs() > config.pair_max_lateral_separation_m
                || distance > config.leg_recovery_gate_m
            {
                continue;
            }
            if best.is_none_or(|(best_distance, _)| distance < best_distance) {
                best = Some((distance, index));
            }
        }
        let Some((_, index)) = best else {
            return;
        };
        let leg = &self.detections[index];
        let leg_r = config.leg_measurement_sd_m * config.leg_measurement_sd_m;
        let restarted = PlanarFilter::new([leg.x_m, leg.y_m], leg_r, INITIAL_VELOCITY_VARIANCE);
        if hidden_is_left {
            track.left = restarted;
            association.left = Some(index);
        } else {
            track.right = restarted;
            association.right = Some(index);
        }
    }

    /// Starts a track from the pair of detections closest to the nominal midpoint.
    fn acquire(&mut self, now: f64, lost_now: bool) -> FeetEstimate {
        let config = &self.config;
        let [nominal_x, nominal_y] = config.nominal_midpoint_m;
        let mut best: Option<(f64, usize, usize)> = None;
        for i in 0..self.detections.len() {
            for j in i + 1..self.detections.len() {
                let (a, b) = (&self.detections[i], &self.detections[j]);
                let separation = (a.x_m - b.x_m).hypot(a.y_m - b.y_m);
                if separation < config.pair_min_separation_m
                    || separation > config.pair_max_separation_m
                    || (a.y_m - b.y_m).abs() > config.pair_max_lateral_separation_m
                {
                    continue;
                }
                let (mx, my) = ((a.x_m + b.x_m) / 2.0, (a.y_m + b.y_m) / 2.0);
                let cost = (mx - nominal_x).hypot(my - nominal_y);
                if best.is_none_or(|(best_cost, _, _)| cost < best_cost) {
                    best = Some((cost, i, j));
                }
            }
        }
        let Some((_, i, j)) = best else {
            return self.estimate_without_track(now, lost_now, 0);
        };
        let (left, right) = if self.detections[i].y_m >= self.detections[j].y_m {
            (i, j)
        } else {
            (j, i)
        };
        let leg_r = config.leg_measurement_sd_m * config.leg_measurement_sd_m;
        let mut left_shape = LearntShape::UNSEEN;
        let mut right_shape = LearntShape::UNSEEN;
        let a = self.leg_centre(left, &mut left_shape);
        let b = self.leg_centre(right, &mut right_shape);
        let track = Track {
            left: PlanarFilter::new(a, leg_r, INITIAL_VELOCITY_VARIANCE),
            right: PlanarFilter::new(b, leg_r, INITIAL_VELOCITY_VARIANCE),
            left_shape,
            right_shape,
            midpoint: PlanarFilter::new(
                [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0],
                leg_r / 2.0,
                INITIAL_VELOCITY_VARIANCE,
            ),
            last_any_leg_s: now,
            last_both_legs_s: now,
            missed_scans: 0,
        };
        self.track = Some(track);
        self.ever_acquired = true;
        let association = Association {
            left: Some(left),
            right: Some(right),
        };
        self.estimate(now, &track, TrackStatus::Tracking, association, 2)
    }

    fn estimate_without_track(&self, now: f64, lost_now: bool, matched: usize) -> FeetEstimate {
        let status = if lost_now || self.ever_acquired {
            TrackStatus::Lost
        } else {
            TrackStatus::Searching
        };
        FeetEstimate {
            time_s: now,
            status,
            midpoint: None,
            left_leg: None,
            right_leg: None,
            legs_in_scan: self.detections.len(),
            legs_matched: matched,
            confidence: 0.0,
        }
    }

    fn estimate(
        &self,
        now: f64,
        track: &Track,
        status: TrackStatus,
        association: Association,
        matched: usize,
    ) -> FeetEstimate {
        let [x, y] = track.midpoint.position();
        let [vx, vy] = track.midpoint.velocity();
        let sd = track.midpoint.position_variance().sqrt();
        let leg = |filter: &PlanarFilter, detected: bool| {
            let [x, y] = filter.position();
            Some(TrackedLeg {
                x_m: x,
                y_m: y,
                detected,
            })
        };
        FeetEstimate {
            time_s: now,
            status,
            midpoint: Some(FeetMidpoint {
                x_m: x,
                y_m: y,
                vx_mps: vx,
                vy_mps: vy,
                distance_m: x.hypot(y),
                position_sd_m: sd,
            }),
            left_leg: leg(&track.left, association.left.is_some()),
            right_leg: leg(&track.right, association.right.is_some()),
            legs_in_scan: self.detections.len(),
            legs_matched: matched,
            confidence: (1.0 - sd / self.config.zero_confidence_sd_m).clamp(0.0, 1.0),
        }
    }
}
