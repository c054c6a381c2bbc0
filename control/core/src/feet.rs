//! Where the user's feet are *now*: latency compensation and filtering of the feet measurement.
//!
//! A feet measurement is old when the controller gets it: the laser took the scan, the tracker
//! processed it, and it waited for the next cycle (10 ms and more; a 10 Hz laser adds up to
//! 100 ms between scans). Meanwhile the robot moved, and so did the user. This module
//!
//! 1. integrates the robot's own motion (odometry: the measured wheel velocities) into a pose in
//!    an *odometry frame*, a world frame that starts wherever the robot starts, and keeps the
//!    last second of poses with their instants;
//! 2. places each new measurement in the odometry frame with the pose the robot had at the
//!    measurement's stamp (interpolated in that history): the robot's motion over the delay is
//!    removed exactly, whatever the delay;
//! 3. filters the feet midpoint there with a Kalman filter (constant velocity, white
//!    acceleration; both axes alike), run at the measurements' own stamps, so delayed and
//!    irregular measurements are handled as what they are;
//! 4. predicts the filtered position to the cycle's instant with the tracked feet velocity, and
//!    expresses position and velocity in the robot frame of now.
//!
//! The filter averages the measurement noise while the user stands or walks steadily. A user
//! who stops dead (a stumble) or starts off breaks the constant-velocity assumption. Two
//! motion models run side by side as an interacting multiple model filter (IMM: Blom and
//! Bar-Shalom 1988): *steady* (white acceleration of `process_noise`) and *manoeuvring*
//! (`maneuver_process_noise`). Each measurement weighs them by how well each predicted it, and
//! the estimate is their mixture: the steady model smooths the noise, and within a few
//! measurements of a stop the manoeuvring one takes over, without the jumps of a filter whose
//! noise is switched by a threshold.
//!
//! The filter's own position variance, predicted to now, says how well the feet are known;
//! the controller tightens the distance bounds by `confidence` standard deviations of it
//! (a robust invariant set: the bound holds for every feet position the estimate does not rule
//! out).
//!
//! Everything is fixed-size; nothing allocates.

use std::time::{Duration, Instant};

use crate::config::EstimatorConfig;
use crate::types::{FeetMeasurement, Twist};

/// Cycles of pose history kept: 256 ms at 1 kHz, several times any laser's latency (a
/// measurement older than that is placed with the oldest pose kept). Small on purpose: the
/// controller lives on the control thread's stack.
pub(crate) const POSE_HISTORY: usize = 256;

/// Mean time the user's motion stays steady between manoeuvres \[s\] (the IMM's switching
/// probability from steady to manoeuvring is `1 - exp(-dt / STEADY_TIME)`).
const STEADY_TIME: f64 = 2.0;
/// Mean duration of a manoeuvre (a stop, a start) \[s\].
const MANEUVER_TIME: f64 = 0.3;
/// Model probability from which a measurement counts as taken in a manoeuvre (statistics).
const MANEUVER_PROBABILITY: f64 = 0.5;

/// Weight of each new measurement in the averages of latency and spacing.
const TIMING_SMOOTHING: f64 = 0.1;

/// Velocity spread of a track's start \[m/s\]: a user may already be walking.
const INITIAL_VELOCITY_SD: f64 = 0.3;

/// Planar pose in the odometry frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
struct Pose {
    x: f64,
    y: f64,
    theta: f64,
}

impl Pose {
    /// World (odometry-frame) point of robot-frame point `p`.
    fn to_world(self, [px, py]: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        [self.x + c * px - s * py, self.y + s * px + c * py]
    }

    /// Robot-frame coordinates of world point `w`.
    fn to_robot(self, [wx, wy]: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        let (dx, dy) = (wx - self.x, wy - self.y);
        [c * dx + s * dy, -s * dx + c * dy]
    }

    /// Robot-frame components of world vector `w`.
    fn rotate_to_robot(self, [wx, wy]: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        [c * wx + s * wy, -s * wx + c * wy]
    }
}

/// The robot's recent poses, newest last, in a fixed ring.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct PoseHistory {
    #[serde(with = "crate::state::stamp_array")]
    at: [Option<Instant>; POSE_HISTORY],
    #[serde(with = "crate::state::array")]
    pose: [Pose; POSE_HISTORY],
    newest: usize,
}

impl PoseHistory {
    fn new() -> Self {
        Self {
            at: [None; POSE_HISTORY],
            pose: [Pose::default(); POSE_HISTORY],
            newest: 0,
        }
    }

    fn push(&mut self, at: Instant, pose: Pose) {
        self.newest = (self.newest + 1) % POSE_HISTORY;
        self.at[self.newest] = Some(at);
        self.pose[self.newest] = pose;
    }

    /// The pose at `when`, interpolated between the two poses around it; the oldest pose kept
    /// for anything older, the newest for anything newer.
    fn at(&self, when: Instant) -> Pose {
        let mut later = self.newest;
        let (Some(newest_at), newest) = (self.at[later], self.pose[later]) else {
            return Pose::default();
        };
        if when >= newest_at {
            return newest;
        }
        let mut later_at = newest_at;
        for _ in 1..POSE_HISTORY {
            let earlier = (later + POSE_HISTORY - 1) % POSE_HISTORY;
            let Some(earlier_at) = self.at[earlier] else {
                break;
            };
            if earlier_at <= when {
                let span = (later_at - earlier_at).as_secs_f64();
                let share = if span > 0.0 {
                    (when - earlier_at).as_secs_f64() / span
                } else {
                    1.0
                };
                let (a, b) = (self.pose[earlier], self.pose[later]);
                return Pose {
                    x: a.x + share * (b.x - a.x),
                    y: a.y + share * (b.y - a.y),
                    theta: a.theta + share * (b.theta - a.theta),
                };
            }
            later = earlier;
            later_at = earlier_at;
        }
        self.pose[later]
    }
}

/// Position and velocity along one axis with their covariance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Axis {
    position: f64,
    velocity: f64,
    pp: f64,
    pv: f64,
    vv: f64,
}

impl Axis {
    fn new(position: f64, position_variance: f64) -> Self {
        Self {
            position,
            velocity: 0.0,
            pp: position_variance,
            pv: 0.0,
            vv: INITIAL_VELOCITY_SD * INITIAL_VELOCITY_SD,
        }
    }

    /// Constant velocity over `dt` with white acceleration of spectral density `q`.
    fn predicted(&self, dt: f64, q: f64) -> Self {
        Self {
            position: self.position + self.velocity * dt,
            velocity: self.velocity,
            pp: self.pp + dt * (2.0 * self.pv + dt * self.vv) + q * dt * dt * dt / 3.0,
            pv: self.pv + dt * self.vv + q * dt * dt / 2.0,
            vv: self.vv + q * dt,
        }
    }

    /// Innovation and its variance for a position measurement `z` of variance `r`.
    fn innovation(&self, z: f64, r: f64) -> (f64, f64) {
        (z - self.position, self.pp + r)
    }

    fn updated(&self, z: f64, r: f64) -> Self {
        let (innovation, variance) = self.innovation(z, r);
        let (kp, kv) = (self.pp / variance, self.pv / variance);
        Self {
            position: self.position + kp * innovation,
            velocity: self.velocity + kv * innovation,
            pp: (1.0 - kp) * self.pp,
            pv: (1.0 - kp) * self.pv,
            vv: self.vv - kv * self.pv,
        }
    }
}

/// Moment-matched mixture of axis estimates with weights `w` (summing to 1).
fn mixture<const N: usize>(axes: [&Axis; N], w: [f64; N]) -> Axis {
    let position: f64 = (0..N).map(|i| w[i] * axes[i].position).sum();
    let velocity: f64 = (0..N).map(|i| w[i] * axes[i].velocity).sum();
    let mut mixed = Axis {
        position,
        velocity,
        pp: 0.0,
        pv: 0.0,
        vv: 0.0,
    };
    for i in 0..N {
        let (dp, dv) = (axes[i].position - position, axes[i].velocity - velocity);
        mixed.pp += w[i] * (axes[i].pp + dp * dp);
        mixed.pv += w[i] * (axes[i].pv + dp * dv);
        mixed.vv += w[i] * (axes[i].vv + dv * dv);
    }
    mixed
}

/// The filtered feet midpoint at `at`: per motion model (steady, manoeuvring) both axes of the
/// odometry frame, and the models' probabilities.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Track {
    models: [[Axis; 2]; 2],
    probability: [f64; 2],
    #[serde(with = "crate::state::stamp")]
    at: Instant,
}

impl Track {
    fn new(world: [f64; 2], r: f64, at: Instant) -> Self {
        let axes = [Axis::new(world[0], r), Axis::new(world[1], r)];
        Self {
            models: [axes; 2],
            // A new track: the user may be anywhere in their motion.
            probability: [0.5, 0.5],
            at,
        }
    }

    /// The mixture of both models, per axis.
    fn combined(&self) -> [Axis; 2] {
        core::array::from_fn(|axis| {
            mixture(
                [&self.models[0][axis], &self.models[1][axis]],
                self.probability,
            )
        })
    }

    /// The mixture predicted `dt` ahead with the models' noises weighted by their
    /// probabilities.
    fn predicted(&self, dt: f64, noise: [f64; 2]) -> [Axis; 2] {
        let q = self.probability[0] * noise[0] + self.probability[1] * noise[1];
        self.combined().map(|a| a.predicted(dt, q))
    }

    /// One IMM cycle: mixing, per-model prediction over `dt` and update with the world-frame
    /// position `z` of variance `r`, model probabilities from the likelihoods.
    fn step(&mut self, dt: f64, z: [f64; 2], r: f64, noise: [f64; 2], stamp: Instant) {
        let leave_steady = 1.0 - (-dt / STEADY_TIME).exp();
        let leave_maneuver = 1.0 - (-dt / MANEUVER_TIME).exp();
        let transition = [
            [1.0 - leave_steady, leave_steady],
            [leave_maneuver, 1.0 - leave_maneuver],
        ];
        let prior: [f64; 2] =
            core::array::from_fn(|j| (0..2).map(|i| transition[i][j] * self.probability[i]).sum());
        let mut log_likelihood = [0.0; 2];
        let mut models = self.models;
        for j in 0..2 {
            let weights: [f64; 2] = core::array::from_fn(|i| {
                if prior[j] > 0.0 {
                    transition[i][j] * self.probability[i] / prior[j]
                } else {
                    0.5
                }
            });
            for axis in 0..2 {
                let mixed = mixture([&self.models[0][axis], &self.models[1][axis]], weights);
                let predicted = mixed.predicted(dt, noise[j]);
                let (innovation, variance) = predicted.innovation(z[axis], r);
                log_likelihood[j] -= 0.5 * (innovation * innovation / variance + variance.ln());
                models[j][axis] = predicted.updated(z[axis], r);
            }
        }
        let best = log_likelihood[0].max(log_likelihood[1]);
        let weight: [f64; 2] =
            core::array::from_fn(|j| prior[j] * (log_likelihood[j] - best).exp());
        let total = weight[0] + weight[1];
        self.probability = if total.is_finite() && total > 0.0 {
            [weight[0] / total, weight[1] / total]
        } else {
            [0.5, 0.5]
        };
        self.models = models;
        self.at = stamp;
    }
}

/// State of the feet measurement stream this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum FeetStatus {
    /// No usable measurement has been received yet (or since the track was given up).
    Missing,
    /// The latest measurement is older than the timeout.
    Stale,
    /// A measurement newer than the timeout is held.
    Fresh,
}

/// What the supervisor gets about the feet this cycle, in the robot frame of now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FeetNow {
    /// Feet midpoint \[m\], predicted to the cycle's instant.
    pub position: [f64; 2],
    /// Feet midpoint velocity over ground, in robot axes \[m/s\].
    pub velocity: [f64; 2],
    /// Standard deviation of the position along each axis \[m\].
    pub position_sd: f64,
    /// How far the estimate was predicted: from the latest measurement's stamp to now.
    pub age: Duration,
}

/// One cycle's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FeetUpdate {
    pub status: FeetStatus,
    pub feet: Option<FeetNow>,
    /// A new measurement was taken in this cycle, with its robot-frame position.
    pub new_measurement: Option<[f64; 2]>,
}

/// Latency-compensating feet estimator.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct FeetEstimator {
    config: EstimatorConfig,
    poses: PoseHistory,
    pose: Pose,
    previous_twist: Twist,
    track: Option<Track>,
    latest_sequence: Option<u64>,
    #[serde(with = "crate::state::optional_stamp")]
    latest_stamp: Option<Instant>,
    since_new: f64,
    // Fading averages of the measurements' latency at arrival and of their spacing [s].
    arrival_age: f64,
    interval: f64,
    maneuvers: u64,
    /// What the controller was shown just before the latest measurement, less the new
    /// estimate then (odometry frame): handed over to the new estimate over the blend span.
    blend: CorrectionBlend,
}

/// A measurement's correction spread over time: the controller is shown the new estimate plus
/// `(1 - w)` of what it was shown before less the new estimate, `w` rising from 0 to 1 over
/// `span` from `at`. The shown feet then move continuously instead of jumping at every
/// measurement (at a 10 Hz laser the jumps were the largest velocity steps of the barrier
/// policy, `docs/simulation.md`).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
struct CorrectionBlend {
    #[serde(with = "crate::state::optional_stamp")]
    at: Option<Instant>,
    span: f64,
    position: [f64; 2],
    velocity: [f64; 2],
}

impl CorrectionBlend {
    /// The share of the old offset still shown at `now`, and the offset then (position
    /// carried along by its velocity).
    fn offset(&self, now: Instant) -> Option<(f64, [f64; 2], [f64; 2])> {
        let at = self.at?;
        let elapsed = now.saturating_duration_since(at).as_secs_f64();
        if elapsed >= self.span {
            return None;
        }
        let left = 1.0 - elapsed / self.span;
        let position = [
            self.position[0] + self.velocity[0] * elapsed,
            self.position[1] + self.velocity[1] * elapsed,
        ];
        Some((left, position, self.velocity))
    }
}

impl FeetEstimator {
    pub fn new(config: EstimatorConfig) -> Self {
        Self {
            config,
            poses: PoseHistory::new(),
            pose: Pose::default(),
            previous_twist: Twist::default(),
            track: None,
            latest_sequence: None,
            latest_stamp: None,
            since_new: 0.0,
            arrival_age: 0.0,
            interval: 0.0,
            maneuvers: 0,
            blend: CorrectionBlend::default(),
        }
    }

    /// Measurements so far after which the manoeuvring model was the more probable one.
    pub fn maneuvers(&self) -> u64 {
        self.maneuvers
    }

    /// One control cycle at `now`, `dt` after the previous one, with the measured robot twist
    /// and the latest feet measurement (possibly the same as last cycle).
    pub fn update(
        &mut self,
        feet: Option<&FeetMeasurement>,
        robot: Twist,
        now: Instant,
        dt: f64,
    ) -> FeetUpdate {
        self.advance_pose(robot, now, dt);
        self.since_new += dt;
        let mut new_measurement = None;
        let usable = feet.filter(|m| m.x.is_finite() && m.y.is_finite());
        if let Some(m) = usable
            && self.latest_sequence != Some(m.sequence)
        {
            self.latest_sequence = Some(m.sequence);
            if self.accept(m, now) {
                new_measurement = Some([m.x, m.y]);
            }
        }
        let status = match self.latest_stamp {
            _ if self.track.is_none() => FeetStatus::Missing,
            Some(stamp) if self.age(stamp, now) > self.config.feet_timeout => FeetStatus::Stale,
            _ if self.since_new > self.config.feet_timeout => FeetStatus::Stale,
            _ => FeetStatus::Fresh,
        };
        FeetUpdate {
            status,
            feet: self.track.map(|track| self.now_from(track, now)),
            new_measurement,
        }
    }

    /// Age of `stamp` at `now` \[s\]; a stamp after `now` (a clock error) counts as new.
    fn age(&self, stamp: Instant, now: Instant) -> f64 {
        now.saturating_duration_since(stamp).as_secs_f64()
    }

    fn advance_pose(&mut self, robot: Twist, now: Instant, dt: f64) {
        // The twist measured now and the one measured a cycle ago bracket the motion since:
        // trapezoidal rule on the speeds, midpoint rule on the heading.
        let v = 0.5 * (robot.v + self.previous_twist.v);
        let omega = 0.5 * (robot.omega + self.previous_twist.omega);
        self.previous_twist = robot;
        let mid = self.pose.theta + 0.5 * omega * dt;
        self.pose.x += v * mid.cos() * dt;
        self.pose.y += v * mid.sin() * dt;
        self.pose.theta += omega * dt;
        self.poses.push(now, self.pose);
    }

    /// Takes a new measurement into the track; false if it was too old to use.
    fn accept(&mut self, m: &FeetMeasurement, now: Instant) -> bool {
        // A stamp after now is a clock error: the measurement cannot be from the future.
        let stamp = m.stamp.min(now);
        let world = self.poses.at(stamp).to_world([m.x, m.y]);
        let cfg = &self.config;
        let r = cfg.measurement_noise * cfg.measurement_noise;
        let restart = match (self.track, self.latest_stamp) {
            (None, _) | (_, None) => true,
            // After a gap the old track says nothing about the new one.
            (Some(_), Some(previous)) => {
                self.since_new > cfg.feet_timeout || self.age(previous, stamp) > cfg.feet_timeout
            }
        };
        let arrival_age = self.age(stamp, now);
        let noise = self.noise();
        if restart {
            self.track = Some(Track::new(world, r, stamp));
            self.arrival_age = arrival_age;
            self.interval = 0.0;
            self.blend = CorrectionBlend::default();
        } else if let Some(mut track) = self.track {
            let Some(gap) = stamp.checked_duration_since(track.at) else {
                // Older than what the track already holds: out of order, ignored.
                return false;
            };
            let shown = self.shown_world(&track, now);
            let dt = gap.as_secs_f64();
            self.arrival_age += TIMING_SMOOTHING * (arrival_age - self.arrival_age);
            self.interval += TIMING_SMOOTHING * (dt - self.interval);
            track.step(dt, world, r, noise, stamp);
            if track.probability[1] > MANEUVER_PROBABILITY {
                self.maneuvers += 1;
            }
            let span = self.config.correction_blend * self.interval;
            self.blend = if span > 0.0 {
                let (position, velocity) = self.estimate_world(&track, now);
                CorrectionBlend {
                    at: Some(now),
                    span,
                    position: [shown.0[0] - position[0], shown.0[1] - position[1]],
                    velocity: [shown.1[0] - velocity[0], shown.1[1] - velocity[1]],
                }
            } else {
                CorrectionBlend::default()
            };
            self.track = Some(track);
        }
        self.latest_stamp = Some(stamp);
        self.since_new = 0.0;
        true
    }

    /// Process noise of the steady and the manoeuvring motion model.
    fn noise(&self) -> [f64; 2] {
        [
            self.config.process_noise,
            self.config.maneuver_process_noise,
        ]
    }

    /// The track's estimate predicted to `now`, odometry frame: position and velocity.
    fn estimate_world(&self, track: &Track, now: Instant) -> ([f64; 2], [f64; 2]) {
        let age = now.saturating_duration_since(track.at).as_secs_f64();
        let [x, y] = track.predicted(age, self.noise());
        ([x.position, y.position], [x.velocity, y.velocity])
    }

    /// What the controller is shown at `now`, odometry frame: the estimate plus what is left
    /// of the blended correction.
    fn shown_world(&self, track: &Track, now: Instant) -> ([f64; 2], [f64; 2]) {
        let (mut position, mut velocity) = self.estimate_world(track, now);
        if let Some((left, offset, offset_velocity)) = self.blend.offset(now) {
            for axis in 0..2 {
                position[axis] += left * offset[axis];
                velocity[axis] += left * offset_velocity[axis];
            }
        }
        (position, velocity)
    }

    /// The track predicted to `now`, in the robot frame of now.
    ///
    /// The position's spread is the larger of its spread now and at the age the estimate
    /// usually reaches before the next measurement (latency plus spacing): constant from one
    /// measurement to the next instead of a saw tooth, so the bounds tightened with it do not
    /// jump at every scan, and never below what is known now.
    fn now_from(&self, track: Track, now: Instant) -> FeetNow {
        let age = now.saturating_duration_since(track.at);
        let (position, velocity) = self.shown_world(&track, now);
        let horizon = (self.arrival_age + self.interval).max(age.as_secs_f64());
        let [hx, hy] = track.predicted(horizon, self.noise());
        FeetNow {
            position: self.pose.to_robot(position),
            velocity: self.pose.rotate_to_robot(velocity),
            position_sd: hx.pp.max(hy.pp).max(0.0).sqrt(),
            age,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    fn config() -> EstimatorConfig {
        EstimatorConfig {
            // Room for a 10 Hz sensor with latency.
            feet_timeout: 0.25,
            ..EstimatorConfig::default()
        }
    }

    /// Instants `t` seconds after a base.
    fn at(t: f64) -> Instant {
        use std::sync::OnceLock;
        static BASE: OnceLock<Instant> = OnceLock::new();
        *BASE.get_or_init(Instant::now) + Duration::from_secs_f64(t)
    }

    /// A robot driving straight at `robot_v` from the origin, the user `x0` behind it walking
    /// at `human_v` (world x), measured at `rate` Hz, delivered `latency` s late, noise-free.
    fn run(
        robot_v: f64,
        human_v: impl Fn(f64) -> f64,
        x0: f64,
        rate: f64,
        latency: f64,
        seconds: f64,
    ) -> Vec<(f64, [f64; 2], FeetUpdate)> {
        let mut estimator = FeetEstimator::new(config());
        replay(&mut estimator, robot_v, human_v, x0, rate, latency, seconds)
    }

    /// [`run`] with a given estimator.
    fn replay(
        estimator: &mut FeetEstimator,
        robot_v: f64,
        human_v: impl Fn(f64) -> f64,
        x0: f64,
        rate: f64,
        latency: f64,
        seconds: f64,
    ) -> Vec<(f64, [f64; 2], FeetUpdate)> {
        let mut human_x = x0;
        let mut history: Vec<(f64, f64)> = Vec::new(); // (t, relative x)
        let mut next_sample = 0.0;
        let mut sequence = 0;
        let mut delivered: Option<FeetMeasurement> = None;
        let mut pending: Vec<FeetMeasurement> = Vec::new();
        let mut out = Vec::new();
        for k in 0..(seconds / DT) as usize {
            let t = k as f64 * DT;
            let robot_x = robot_v * t;
            history.push((t, human_x - robot_x));
            if t + 1e-9 >= next_sample {
                sequence += 1;
                pending.push(FeetMeasurement::new(
                    human_x - robot_x,
                    0.0,
                    sequence,
                    at(t),
                ));
                next_sample += 1.0 / rate;
            }
            while pending
                .first()
                .is_some_and(|m| (m.stamp - at(0.0)).as_secs_f64() + latency <= t + 1e-9)
            {
                delivered = Some(pending.remove(0));
            }
            let update = estimator.update(delivered.as_ref(), Twist::new(robot_v, 0.0), at(t), DT);
            out.push((t, [human_x - robot_x, 0.0], update));
            human_x += human_v(t) * DT;
        }
        out
    }

    #[test]
    fn the_robot_motion_over_the_delay_is_removed() {
        // Robot driving away at 0.5 m/s from a standing user, 50 ms latency at 40 Hz: the held
        // measurement is 12-37 mm short of the truth; the estimate is not.
        let out = run(0.5, |_| 0.0, -0.4, 40.0, 0.05, 2.0);
        for (t, truth, update) in &out[200..] {
            let feet = update.feet.expect("tracking");
            assert!(
                (feet.position[0] - truth[0]).abs() < 1e-6,
                "t = {t}: {feet:?} vs {truth:?}"
            );
            assert!(feet.velocity[0].abs() < 1e-6 && update.status == FeetStatus::Fresh);
            assert!(feet.age.as_secs_f64() >= 0.05 - 1e-9);
        }
    }

    #[test]
    fn a_walking_user_is_predicted_with_the_tracked_velocity() {
        // User walking at 0.8 m/s after the robot at 0.8 m/s, measured at 10 Hz with 30 ms
        // latency: between scans the prediction carries the user along.
        let out = run(0.8, |_| 0.8, -0.45, 10.0, 0.03, 5.0);
        for (t, truth, update) in &out[3000..] {
            let feet = update.feet.unwrap();
            assert!(
                (feet.position[0] - truth[0]).abs() < 1e-3,
                "t = {t}: {feet:?}"
            );
            assert!((feet.velocity[0] - 0.8).abs() < 0.01, "t = {t}: {feet:?}");
        }
    }

    #[test]
    fn a_user_who_stops_dead_is_followed_within_a_few_samples() {
        // Walking at 0.8 m/s, stopping at 3 s; 120 Hz, 10 ms latency.
        let out = run(
            0.0,
            |t| if t < 3.0 { 0.8 } else { 0.0 },
            -0.45,
            120.0,
            0.01,
            4.0,
        );
        let error_at = |t: f64| {
            let (_, truth, update) = &out[(t / DT) as usize];
            update.feet.unwrap().position[0] - truth[0]
        };
        assert!(error_at(2.9).abs() < 1e-3);
        // The estimate runs ahead of the stopped user for a few samples (the robot would think
        // the user closer than they are), by at most the distance walked in 35 ms, and the
        // manoeuvring model has caught up 110 ms after the stop, and what the controller is
        // shown one measurement spacing (8 ms) later (measured without the correction blend:
        // at most 24 mm at 41 ms, 1.2 mm at 110 ms).
        for k in 0..1000 {
            let t = 3.0 + k as f64 * DT;
            let error = error_at(t).abs();
            assert!(error < 0.8 * 0.035, "t = {t}: {error}");
            if t > 3.12 {
                assert!(error < 0.002, "t = {t}: {error}");
            }
        }
    }

    #[test]
    fn at_a_10_hz_laser_the_shown_feet_move_without_jumps_and_catch_up_before_the_next_scan() {
        // A user stopping dead in front of a 10 Hz laser (80 ms latency): each scan corrects
        // the estimate by up to centimetres.
        let walk = |t: f64| if t < 3.0 { 0.8 } else { 0.0 };
        let blended = run(0.0, walk, -0.45, 10.0, 0.08, 4.0);
        let stepped = {
            let mut e = FeetEstimator::new(EstimatorConfig {
                correction_blend: 0.0,
                ..config()
            });
            replay(&mut e, 0.0, walk, -0.45, 10.0, 0.08, 4.0)
        };
        let largest_jump = |out: &[(f64, [f64; 2], FeetUpdate)]| {
            out.windows(2)
                .skip(1000)
                .filter_map(|w| Some((w[0].2.feet?.position[0], w[1].2.feet?.position[0])))
                .map(|(a, b)| (b - a).abs())
                .fold(0.0, f64::max)
        };
        let (jump_blended, jump_stepped) = (largest_jump(&blended), largest_jump(&stepped));
        // Stepped: a scan moves the shown feet by 132 mm in one cycle (the stop seen 80 ms
        // late). Blended (the default half spacing): no cycle by more than 3.5 mm (the walk's
        // 0.8 mm and the correction spread over 50 ms).
        assert!(jump_stepped > 0.1, "{jump_stepped}");
        assert!(
            jump_blended < 0.005,
            "{jump_blended} (stepped {jump_stepped})"
        );
        // The blended view hands each correction over before the next scan: one second after
        // the stop it is the estimate again but for a part of the last scan's correction, a
        // tenth of a millimetre by then.
        let at_end = |out: &[(f64, [f64; 2], FeetUpdate)]| out.last().unwrap().2.feet.unwrap();
        let (a, b) = (at_end(&blended), at_end(&stepped));
        assert!((a.position[0] - b.position[0]).abs() < 2e-4, "{a:?} {b:?}");
    }

    #[test]
    fn the_pose_history_interpolates_between_cycles() {
        let mut estimator = FeetEstimator::new(config());
        for k in 0..100 {
            estimator.update(None, Twist::new(1.0, 0.0), at(k as f64 * DT), DT);
        }
        // Pose x at cycle k is (k + 0.5) mm (the first cycle averages with the twist at rest).
        let pose = estimator.poses.at(at(50.5 * DT));
        assert!((pose.x - 0.051).abs() < 1e-9, "{pose:?}");
        assert_eq!(estimator.poses.at(at(1.0)).x, estimator.pose.x);
    }

    #[test]
    fn noise_is_averaged_for_a_standing_user() {
        // 5 mm noise at 120 Hz: the filtered position scatters far less than one measurement.
        let mut estimator = FeetEstimator::new(config());
        let mut lcg: u64 = 7;
        let mut gauss = move || {
            let mut sum = 0.0;
            for _ in 0..12 {
                lcg = lcg
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                sum += (lcg >> 11) as f64 / (1u64 << 53) as f64;
            }
            sum - 6.0
        };
        let mut feet = None;
        let mut errors = Vec::new();
        for k in 0..20_000u64 {
            let t = k as f64 * DT;
            if k % 8 == 0 {
                feet = Some(FeetMeasurement::new(
                    -0.5 + 0.005 * gauss(),
                    0.005 * gauss(),
                    k,
                    at(t),
                ));
            }
            let update = estimator.update(feet.as_ref(), Twist::default(), at(t), DT);
            if k > 2000 {
                let p = update.feet.unwrap().position;
                errors.push(p[0] + 0.5);
            }
        }
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!(rms < 0.002, "rms {rms}");
        assert!(estimator.maneuvers() < 20, "{}", estimator.maneuvers());
    }

    #[test]
    fn stale_missing_and_out_of_order_measurements() {
        let mut estimator = FeetEstimator::new(EstimatorConfig::default());
        assert_eq!(
            estimator.update(None, Twist::default(), at(0.0), DT).status,
            FeetStatus::Missing
        );
        let m = FeetMeasurement::new(-0.4, 0.0, 1, at(0.0));
        let u = estimator.update(Some(&m), Twist::default(), at(0.001), DT);
        assert_eq!(u.status, FeetStatus::Fresh);
        assert_eq!(u.new_measurement, Some([-0.4, 0.0]));
        // An older measurement under a new sequence number changes nothing.
        let old = FeetMeasurement::new(-0.9, 0.0, 2, at(0.0) - Duration::from_millis(5));
        let u = estimator.update(Some(&old), Twist::default(), at(0.002), DT);
        assert_eq!(u.new_measurement, None);
        assert!((u.feet.unwrap().position[0] + 0.4).abs() < 1e-12);
        // The same one, held: stale once its stamp is older than the timeout (0.1 s).
        let mut status = FeetStatus::Fresh;
        for k in 3..=102 {
            status = estimator
                .update(Some(&m), Twist::default(), at(k as f64 * DT), DT)
                .status;
        }
        assert_eq!(status, FeetStatus::Stale);
        // A new measurement after the gap starts a new track at its own position.
        let next = FeetMeasurement::new(-0.6, 0.0, 3, at(0.2));
        let u = estimator.update(Some(&next), Twist::default(), at(0.2), DT);
        assert_eq!(u.status, FeetStatus::Fresh);
        let feet = u.feet.unwrap();
        assert!((feet.position[0] + 0.6).abs() < 1e-12 && feet.velocity == [0.0, 0.0]);
        // Non-finite positions are not taken.
        let bad = FeetMeasurement::new(f64::NAN, 0.0, 4, at(0.21));
        let u = estimator.update(Some(&bad), Twist::default(), at(0.21), DT);
        assert_eq!(u.new_measurement, None);
    }

    #[test]
    fn rotation_of_the_robot_is_accounted_for() {
        // Robot turning in place at 0.5 rad/s, user standing 0.4 m behind where it started:
        // in the robot frame the feet circle around the origin.
        let mut estimator = FeetEstimator::new(config());
        let omega = 0.5;
        let mut feet = None;
        let mut last = None;
        for k in 0..3000u64 {
            let t = k as f64 * DT;
            let theta = omega * t;
            let (s, c) = (-theta).sin_cos();
            if k % 8 == 0 {
                feet = Some(FeetMeasurement::new(-0.4 * c, -0.4 * s, k, at(t)));
            }
            // Odometry: the heading after this cycle is omega (t + dt).
            last = Some((
                estimator.update(feet.as_ref(), Twist::new(0.0, omega), at(t), DT),
                theta,
            ));
        }
        let (update, _) = last.unwrap();
        let feet = update.feet.unwrap();
        assert!(feet.velocity[0].hypot(feet.velocity[1]) < 1e-3, "{feet:?}");
        assert!((feet.position[0].hypot(feet.position[1]) - 0.4).abs() < 1e-3);
    }
}
