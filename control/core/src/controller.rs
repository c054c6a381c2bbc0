//! The complete control cycle: admittance, feet estimation, invariance supervision of the
//! distance constraints, limits and differential-drive kinematics.
//!
//! [`Controller::step`] runs the phases in order, each in its own method:
//! 1. [`Controller::period`]: the cycle's period from successive instants, and its checks;
//! 2. [`Controller::nominal`]: the admittance (nominal controller) and its rate of change;
//! 3. [`Controller::odometry`]: the measured robot twist;
//! 4. the feet estimate ([`crate::feet`]) and the measured output rate;
//! 5. [`Controller::supervise`]: the constraints and the policy's correction;
//! 6. [`Controller::command`]: limits, the controlled stop, wheel speeds;
//! 7. [`Controller::report`].

use std::time::{Duration, Instant};

use crate::admittance::Admittance;
use crate::config::{ConfigError, ConflictResponse, ControllerConfig, Policy};
use crate::constraints::{COLLISION, DistanceConstraints, FALL};
use crate::feet::{FeetEstimator, FeetStatus, FeetUpdate};
use crate::filter::Butterworth3;
use crate::kinematics::DiffDrive;
use crate::pacing::StopPacer;
use crate::policy::Switching;
use crate::supervisor::{Correction, Supervisor};
use crate::types::{
    ConstraintMode, ConstraintReport, Odometry, StepInput, StepReport, StopReason, Twist,
    WheelSpeeds,
};

/// The first reason for a controlled stop found in this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Stop(Option<StopReason>);

impl Stop {
    fn because(&mut self, reason: StopReason) {
        self.0.get_or_insert(reason);
    }
}

/// What the supervision phase decided.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Supervision {
    constraints: Option<DistanceConstraints>,
    correction: Option<Correction<2, 2>>,
    modes: [ConstraintMode; 2],
    margin: f64,
}

/// Admittance controller supervised by invariance control. See the crate docs for an example.
#[derive(Debug, Clone)]
pub struct Controller {
    pub(crate) config: ControllerConfig,
    pub(crate) admittance: Admittance,
    pub(crate) drive: DiffDrive,
    pub(crate) feet: FeetEstimator,
    pub(crate) supervisor: Supervisor<2, 2>,
    pub(crate) switching: Switching,
    pub(crate) previous_now: Option<Instant>,
    pub(crate) elapsed: Duration,
    pub(crate) previous_nominal: Twist,
    pub(crate) previous_applied: Twist,
    // Rate of change of the nominal input (eq. 21), Butterworth-filtered.
    pub(crate) nominal_rate: [Butterworth3; 2],
    // d(d^2)/dt across new measurements, held between them and Butterworth-filtered (report).
    pub(crate) distance_rate: Butterworth3,
    pub(crate) held_distance_rate: f64,
    pub(crate) last_measurement: Option<(Instant, f64)>,
    // The measured twists of the last cycles, which pace every controlled stop.
    pub(crate) pacer: StopPacer,
}

impl Controller {
    /// A controller at rest; fails if `config.validate()` does.
    pub fn new(config: ControllerConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let filter = Butterworth3::new(config.estimator.cutoff);
        Ok(Self {
            admittance: Admittance::new(&config.admittance, &config.limits, config.control_period),
            drive: DiffDrive::new(&config.drive),
            feet: FeetEstimator::new(config.estimator),
            supervisor: Supervisor::new(
                config.supervisor.input_weights,
                config.supervisor.feasibility_tolerance,
            )
            .with_input_limits([config.limits.max_speed, config.limits.max_yaw_rate]),
            switching: Switching::default(),
            previous_now: None,
            elapsed: Duration::ZERO,
            previous_nominal: Twist::default(),
            previous_applied: Twist::default(),
            nominal_rate: [filter; 2],
            distance_rate: filter,
            held_distance_rate: 0.0,
            last_measurement: None,
            pacer: StopPacer::default(),
            config,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The supervision policy in use.
    pub fn policy(&self) -> Policy {
        self.config.policy
    }

    /// Changes the supervision policy from the next cycle on (state is kept).
    pub fn set_policy(&mut self, policy: Policy) {
        self.config.policy = policy;
        self.switching.release();
    }

    /// One cycle of a controlled stop from `command` (the twist sent last cycle) over `dt`
    /// seconds: toward zero at `limits.stop_deceleration` / `stop_yaw_deceleration`, paced by
    /// the measured deceleration of the last cycles' odometry so that the robot itself never
    /// decelerates harder than the limits (see [`crate::pacing`]'s constants). Pass
    /// `odometry_measured = false` when this cycle's odometry was not a fresh measurement: the
    /// plain ramp then.
    pub fn stop_ramp(&self, command: Twist, dt: f64, odometry_measured: bool) -> Twist {
        let limits = &self.config.limits;
        let allowed = self.pacer.allowed_changes(
            command,
            [limits.stop_deceleration, limits.stop_yaw_deceleration],
            dt,
            odometry_measured,
        );
        Twist::new(
            toward_zero(command.v, allowed[0]),
            toward_zero(command.omega, allowed[1]),
        )
    }

    /// The differential-drive kinematics in use.
    pub fn drive(&self) -> &DiffDrive {
        &self.drive
    }

    /// Feet measurements so far that the estimator took as a change of the user's motion (a
    /// stop, a start): a figure for tuning `estimator.maneuver_gate`.
    pub fn feet_maneuvers(&self) -> u64 {
        self.feet.maneuvers()
    }

    /// Back to rest: admittance, estimator and time cleared.
    pub fn reset(&mut self) {
        let config = self.config;
        // `new` cannot fail: the config was validated when this controller was built.
        if let Ok(fresh) = Self::new(config) {
            *self = fresh;
        }
    }

    /// Runs one control cycle. Allocation-free; never panics on bad input (bad input leads to a
    /// controlled stop, reported in [`StepReport::stop`]).
    pub fn step(&mut self, input: &StepInput) -> StepReport {
        let mut stop = Stop::default();
        let dt = self.period(input.now, &mut stop);
        let (nominal, nominal_change) = self.nominal(input, dt, &mut stop);
        let odometry = self.odometry(input, &mut stop);
        self.pacer.record(self.elapsed.as_secs_f64(), odometry);
        let feet = self
            .feet
            .update(input.feet.as_ref(), odometry, input.now, dt);
        let measured_rate = self.measured_rate(&feet, input.feet.map(|m| m.stamp), dt);
        let supervision = self.supervise(&feet, odometry, nominal, &nominal_change, &mut stop);
        let supervised = supervision
            .correction
            .map_or(nominal, |c| Twist::from_array(c.input));
        let (wheels, wheel_scale) = self.command(supervised, dt, stop);
        self.report(
            dt,
            nominal,
            supervised,
            wheels,
            wheel_scale,
            &feet,
            &supervision,
            measured_rate,
            stop,
        )
    }

    /// The period since the previous cycle \[s\], checked: the configured period on the first
    /// cycle and for a `now` that is not after the previous one, `max_time_step` for a longer
    /// one (a missed deadline).
    fn period(&mut self, now: Instant, stop: &mut Stop) -> f64 {
        let cfg = &self.config;
        let dt = match self.previous_now {
            None => cfg.control_period,
            Some(previous) => match now.checked_duration_since(previous) {
                Some(period) if period > Duration::ZERO => {
                    let period = period.as_secs_f64();
                    if period > cfg.max_time_step {
                        stop.because(StopReason::MissedDeadline);
                        cfg.max_time_step
                    } else {
                        period
                    }
                }
                _ => {
                    stop.because(StopReason::InvalidTimeStep);
                    cfg.control_period
                }
            },
        };
        // A `now` before the previous one is not taken as the new reference: the next good
        // cycle then measures its period from the last good one.
        if self.previous_now.is_none_or(|previous| now > previous) {
            self.previous_now = Some(now);
        }
        self.elapsed += Duration::from_secs_f64(dt);
        dt
    }

    /// The admittance's nominal twist and its filtered rate of change (eq. 21's `du_nom/dt`).
    fn nominal(&mut self, input: &StepInput, dt: f64, stop: &mut Stop) -> (Twist, [f64; 2]) {
        let (force, moment) = if input.force.is_finite() && input.moment.is_finite() {
            (input.force, input.moment)
        } else {
            stop.because(StopReason::InvalidForce);
            (0.0, 0.0)
        };
        let nominal = self.admittance.step(force, moment, dt);
        let raw = [
            (nominal.v - self.previous_nominal.v) / dt,
            (nominal.omega - self.previous_nominal.omega) / dt,
        ];
        self.previous_nominal = nominal;
        let change = [
            self.nominal_rate[0].step(raw[0], dt),
            self.nominal_rate[1].step(raw[1], dt),
        ];
        (nominal, change)
    }

    /// The measured twist, or the previous command if the measurement is not finite.
    fn odometry(&self, input: &StepInput, stop: &mut Stop) -> Twist {
        let measured = match input.odometry {
            Odometry::Body(twist) => twist,
            Odometry::Wheels(wheels) => self.drive.twist(wheels),
        };
        if measured.v.is_finite() && measured.omega.is_finite() {
            measured
        } else {
            stop.because(StopReason::InvalidOdometry);
            self.previous_applied
        }
    }

    /// `d(d^2)/dt` straight from the measurements (across their stamps), held between them and
    /// low-pass filtered: the paper's measured output rate, for the report.
    fn measured_rate(&mut self, feet: &FeetUpdate, stamp: Option<Instant>, dt: f64) -> f64 {
        if let (Some([x, y]), Some(stamp)) = (feet.new_measurement, stamp) {
            let d_squared = x * x + y * y;
            match self.last_measurement {
                Some((previous, previous_d_squared)) if feet.status == FeetStatus::Fresh => {
                    if let Some(gap) = stamp.checked_duration_since(previous)
                        && !gap.is_zero()
                    {
                        self.held_distance_rate =
                            (d_squared - previous_d_squared) / gap.as_secs_f64();
                    }
                }
                _ => {
                    self.held_distance_rate = 0.0;
                    self.distance_rate.reset_to(0.0);
                }
            }
            self.last_measurement = Some((stamp, d_squared));
        }
        self.distance_rate.step(self.held_distance_rate, dt)
    }

    /// Builds the constraints from the feet estimate and applies the policy.
    fn supervise(
        &mut self,
        feet: &FeetUpdate,
        odometry: Twist,
        nominal: Twist,
        nominal_change: &[f64; 2],
        stop: &mut Stop,
    ) -> Supervision {
        let cfg = &self.config;
        let margin = feet
            .feet
            .map_or(0.0, |f| cfg.estimator.confidence * f.position_sd);
        let constraints = feet
            .feet
            .map(|f| DistanceConstraints::new(cfg, f.position, f.velocity, odometry, margin));
        let mut supervision = Supervision {
            constraints,
            correction: None,
            modes: [ConstraintMode::Nominal; 2],
            margin,
        };
        if cfg.policy == Policy::Nominal {
            return supervision;
        }
        match (feet.status, &constraints) {
            (FeetStatus::Missing, _) | (_, None) => {
                self.switching.release();
                stop.because(StopReason::FeetMissing);
            }
            (FeetStatus::Stale, _) => {
                self.switching.release();
                stop.because(StopReason::FeetStale);
            }
            (FeetStatus::Fresh, Some(constraints)) => {
                let (correction, modes) = self.switching.supervise(
                    cfg,
                    &self.supervisor,
                    constraints,
                    &nominal.to_array(),
                    nominal_change,
                );
                if correction.conflict
                    && cfg.supervisor.conflict_response == ConflictResponse::ControlledStop
                {
                    stop.because(StopReason::Conflict);
                }
                supervision.correction = Some(correction);
                supervision.modes = modes;
            }
        }
        supervision
    }

    /// Limits the supervised twist, ramps it down during a controlled stop, and turns it into
    /// wheel speeds within the wheel limit (scale factor returned).
    fn command(&mut self, supervised: Twist, dt: f64, stop: Stop) -> (WheelSpeeds, f64) {
        let limits = &self.config.limits;
        let mut command = Twist::new(
            supervised.v.clamp(-limits.max_speed, limits.max_speed),
            supervised
                .omega
                .clamp(-limits.max_yaw_rate, limits.max_yaw_rate),
        );
        if stop.0.is_some() {
            let allowed = self.pacer.allowed_changes(
                self.previous_applied,
                [limits.stop_deceleration, limits.stop_yaw_deceleration],
                dt,
                true,
            );
            command = Twist::new(
                stop_ramp(self.previous_applied.v, command.v, allowed[0]),
                stop_ramp(self.previous_applied.omega, command.omega, allowed[1]),
            );
            // Restart from the stopped state, not from a velocity the user never got.
            self.admittance.set_twist(command);
            self.previous_nominal = self.admittance.twist();
        }
        let (wheels, wheel_scale) = self.drive.limit(self.drive.wheel_speeds(command));
        self.previous_applied = self.drive.twist(wheels);
        (wheels, wheel_scale)
    }

    #[allow(clippy::too_many_arguments)]
    fn report(
        &self,
        dt: f64,
        nominal: Twist,
        supervised: Twist,
        wheels: WheelSpeeds,
        wheel_scale: f64,
        feet: &FeetUpdate,
        supervision: &Supervision,
        measured_rate: f64,
        stop: Stop,
    ) -> StepReport {
        let applied = self.previous_applied;
        let u_nom = nominal.to_array();
        let modes = supervision.modes;
        let corrective = if modes.contains(&ConstraintMode::Corrective) {
            supervised
        } else {
            nominal
        };
        let correction = supervision.correction;
        let constraint = |index: usize, measured: f64| {
            let dropped = correction.is_some_and(|c| c.dropped[index]);
            match supervision.constraints {
                None => ConstraintReport {
                    h: f64::NAN,
                    phi: f64::NAN,
                    rate: f64::NAN,
                    rate_nominal: f64::NAN,
                    rate_applied: f64::NAN,
                    rate_measured: f64::NAN,
                    corrective: nominal,
                    mode: modes[index],
                    dropped,
                },
                Some(c) => {
                    let row = c.rows[index];
                    ConstraintReport {
                        h: c.h[index],
                        phi: row.phi,
                        rate: c.rate[index],
                        rate_nominal: row.rate(&u_nom),
                        rate_applied: row.rate(&applied.to_array()),
                        rate_measured: measured,
                        corrective: Twist::from_array(
                            row.project(&u_nom, self.supervisor.weights()),
                        ),
                        mode: modes[index],
                        dropped,
                    }
                }
            }
        };
        let estimate = feet.feet;
        StepReport {
            elapsed: self.elapsed,
            period: dt,
            nominal,
            corrective,
            applied,
            wheels,
            h1: constraint(FALL, measured_rate),
            h2: constraint(COLLISION, -measured_rate),
            feet: estimate.map(|f| f.position),
            distance: estimate.map(|f| f.position[0].hypot(f.position[1])),
            feet_age: estimate.map(|f| f.age),
            distance_margin: supervision.margin,
            human_velocity: estimate.map_or([0.0; 2], |f| f.velocity),
            conflict: correction.is_some_and(|c| c.conflict),
            stop: stop.0,
            wheel_scale,
        }
    }
}

/// Moves `value` toward zero by at most `max_change`.
fn toward_zero(value: f64, max_change: f64) -> f64 {
    if value > 0.0 {
        (value - max_change).max(0.0)
    } else {
        (value + max_change).min(0.0)
    }
}

/// Moves `previous` toward zero by at most `max_change`, but never commands more than `target`
/// when that is already closer to zero in the same direction.
fn stop_ramp(previous: f64, target: f64, max_change: f64) -> f64 {
    let ramped = toward_zero(previous, max_change);
    if target.signum() == ramped.signum() && target.abs() < ramped.abs() {
        target
    } else {
        ramped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::FeetMeasurement;

    const DT: f64 = 0.001;

    /// The cycle instants of a test run: `DT` apart, from an arbitrary base.
    struct Clock {
        base: Instant,
        cycles: u64,
    }

    impl Clock {
        fn new() -> Self {
            // Far enough ahead that instants before the base stay representable.
            Self {
                base: Instant::now() + Duration::from_secs(1000),
                cycles: 0,
            }
        }

        /// The next cycle's start.
        fn tick(&mut self) -> Instant {
            self.cycles += 1;
            self.at(self.cycles as f64 * DT)
        }

        /// The instant `t` seconds after the base (`t >= -1000`).
        fn at(&self, t: f64) -> Instant {
            if t >= 0.0 {
                self.base + Duration::from_secs_f64(t)
            } else {
                self.base - Duration::from_secs_f64(-t)
            }
        }
    }

    /// A controller for the ideal robot of these tests (odometry = command): no wheel lag to
    /// model, so the rows have relative degree 1.
    fn controller(policy: Policy) -> Controller {
        Controller::new(ideal(policy)).unwrap()
    }

    fn ideal(policy: Policy) -> ControllerConfig {
        let mut config = ControllerConfig {
            policy,
            ..ControllerConfig::default()
        };
        config.drive.velocity_time_constant = 0.0;
        config
    }

    /// Feet fixed in the world at `feet_world_x` (robot starts at the origin heading +x), robot
    /// moving straight with ideal odometry; feet sampled at 125 Hz. Returns all reports.
    fn drive_straight(
        ctl: &mut Controller,
        clock: &mut Clock,
        feet_world_x: f64,
        force: impl Fn(f64) -> f64,
        seconds: f64,
    ) -> Vec<StepReport> {
        let mut robot_x = 0.0;
        let mut applied = Twist::default();
        let mut feet = None;
        let mut reports = Vec::new();
        let first = clock.cycles;
        for k in 0..(seconds / DT).round() as u64 {
            let t = k as f64 * DT;
            let now = clock.tick();
            if k % 8 == 0 {
                feet = Some(FeetMeasurement::new(
                    feet_world_x - robot_x,
                    0.0,
                    (first + k) / 8,
                    now,
                ));
            }
            let report = ctl.step(&StepInput {
                now,
                force: force(t),
                moment: 0.0,
                feet,
                odometry: Odometry::Body(applied),
            });
            applied = report.applied;
            robot_x += applied.v * DT;
            reports.push(report);
        }
        reports
    }

    #[test]
    fn classical_policy_holds_a_user_beyond_d_max() {
        let mut clock = Clock::new();
        // Through the controller: user 0.85 m behind (h1 > 0) pushing forward -> corrective,
        // the robot does not move away; pulling backward -> nominal.
        let mut ctl = controller(Policy::Classical);
        let reports = drive_straight(&mut ctl, &mut clock, -0.85, |_| 10.0, 0.5);
        let last = reports.last().unwrap();
        assert_eq!(last.h1.mode, ConstraintMode::Corrective);
        // Corrective target dh1/dt = -k h1: the robot backs up slowly to bring d back to d_max.
        assert!(last.h1.h > 0.0 && last.applied.v < 0.0, "{last:?}");
        assert!(
            (last.h1.rate_applied + 2.0 * last.h1.h).abs() < 1e-9,
            "{last:?}"
        );
        assert!(last.nominal.v > 0.1);
        let mut ctl = controller(Policy::Classical);
        let reports = drive_straight(&mut ctl, &mut clock, -0.85, |_| -10.0, 0.5);
        let last = reports.last().unwrap();
        assert_eq!(last.h1.mode, ConstraintMode::Nominal);
        assert_eq!(last.applied, last.nominal);
    }

    #[test]
    fn modified_policy_hands_back_without_a_jump() {
        let mut clock = Clock::new();
        // User 0.85 m behind pushes (corrective holds the robot), then pulls back: the hand-back
        // to nominal happens within epsilon of the corrective input.
        let mut ctl = controller(Policy::Modified);
        let reports = drive_straight(
            &mut ctl,
            &mut clock,
            -0.85,
            |t| if t < 1.0 { 10.0 } else { -10.0 },
            2.0,
        );
        let switch = reports
            .windows(2)
            .find(|w| {
                w[0].h1.mode == ConstraintMode::Corrective
                    && w[1].h1.mode == ConstraintMode::Nominal
            })
            .expect("hands back to nominal");
        assert!((switch[1].applied.v - switch[0].applied.v).abs() < 0.011);
        assert!(switch[1].nominal.v <= 0.0);
        // Classical hands back as soon as the nominal input points inward: the same here, since
        // the nominal velocity is continuous; both keep d within d_max.
        for r in &reports {
            assert!(r.distance.unwrap() < 0.85 + 1e-3);
        }
    }

    #[test]
    fn barrier_policy_slows_down_before_the_bound_without_switching_jumps() {
        let mut clock = Clock::new();
        let mut ctl = controller(Policy::Barrier);
        // User stands 0.4 m behind and keeps pushing hard.
        let reports = drive_straight(&mut ctl, &mut clock, -0.4, |_| 20.0, 6.0);
        let max_d = reports
            .iter()
            .map(|r| r.distance.unwrap())
            .fold(0.0, f64::max);
        assert!(max_d <= 0.8 + 1e-3, "max d {max_d}");
        assert!(max_d > 0.79, "approaches the bound: {max_d}");
        // Velocity is continuous: never a jump larger than the admittance itself makes.
        // The admittance changes v by at most 1 mm/s per cycle; the barrier bound falls at about
        // alpha * dh/dt / |a| = 4 * 0.6 / 1.4 m/s^2, i.e. under 2 mm/s per cycle. A switch to a
        // corrective input would jump by the whole difference (~0.4 m/s here).
        for w in reports.windows(2) {
            assert!(
                (w[1].applied.v - w[0].applied.v).abs() < 0.003,
                "{:?}",
                w[1]
            );
        }
        assert_eq!(reports.last().unwrap().h1.mode, ConstraintMode::Corrective);
    }

    #[test]
    fn nominal_policy_needs_no_feet_and_follows_the_admittance() {
        let mut clock = Clock::new();
        let mut ctl = controller(Policy::Nominal);
        let mut last = StepReport::default();
        for _ in 0..3000 {
            last = ctl.step(&StepInput {
                force: 10.0,
                ..StepInput::at(clock.tick())
            });
        }
        assert!(last.stop.is_none());
        assert!((last.applied.v - 0.25).abs() < 1e-3);
        assert!(last.h1.h.is_nan() && last.distance.is_none());
    }

    #[test]
    fn supervised_policies_stop_without_feet_and_on_stale_feet() {
        let mut clock = Clock::new();
        for policy in [Policy::Classical, Policy::Modified, Policy::Barrier] {
            let mut ctl = controller(policy);
            let r = ctl.step(&StepInput {
                force: 10.0,
                ..StepInput::at(clock.tick())
            });
            assert_eq!(r.stop, Some(StopReason::FeetMissing));
            assert_eq!(r.applied.v, 0.0);
            // Moving with fresh feet, then the tracker freezes.
            let reports = drive_straight(&mut ctl, &mut clock, -0.4, |_| 10.0, 1.0);
            let moving = reports.last().unwrap().applied.v;
            assert!(moving > 0.15);
            let frozen_at = clock.at(0.0);
            let frozen = reports
                .last()
                .unwrap()
                .feet
                .map(|[x, y]| FeetMeasurement::new(x, y, u64::MAX, frozen_at));
            let mut previous = moving;
            let mut stale_seen = false;
            for _ in 0..400 {
                let r = ctl.step(&StepInput {
                    force: 10.0,
                    feet: frozen,
                    odometry: Odometry::Body(Twist::new(previous, 0.0)),
                    ..StepInput::at(clock.tick())
                });
                if r.stop == Some(StopReason::FeetStale) {
                    stale_seen = true;
                    assert!(
                        previous - r.applied.v <= 1.0 * DT + 1e-12,
                        "ramp, not a jump"
                    );
                }
                previous = r.applied.v;
            }
            assert!(stale_seen, "{policy:?}");
            assert_eq!(previous, 0.0, "{policy:?} stopped");
        }
    }

    #[test]
    fn uncontrollable_conflict_leads_to_a_controlled_stop_or_best_effort() {
        // Feet beside the axle (p_x = 0) and moving away sideways beyond d_max: the input cannot
        // change d, h1 cannot be kept: conflict.
        let run = |response: ConflictResponse| {
            let mut config = ideal(Policy::Classical);
            config.supervisor.conflict_response = response;
            let mut ctl = Controller::new(config).unwrap();
            let mut last = StepReport::default();
            let mut clock = Clock::new();
            for k in 0..500u64 {
                let t = k as f64 * DT;
                let feet = FeetMeasurement::new(
                    0.0,
                    0.82 + 0.2 * t,
                    k / 8,
                    clock.at((k / 8) as f64 * 0.008),
                );
                last = ctl.step(&StepInput {
                    force: 10.0,
                    feet: Some(feet),
                    odometry: Odometry::Body(last.applied),
                    ..StepInput::at(clock.tick())
                });
            }
            last
        };
        let stop = run(ConflictResponse::ControlledStop);
        assert!(stop.conflict && stop.h1.dropped);
        assert_eq!(stop.stop, Some(StopReason::Conflict));
        assert_eq!(stop.applied.v, 0.0);
        let best = run(ConflictResponse::BestEffort);
        assert!(best.conflict && best.stop.is_none());
        assert!(
            best.applied.v > 0.1,
            "nothing to correct with v: nominal kept"
        );
    }

    #[test]
    fn bad_inputs_lead_to_a_controlled_stop() {
        let mut clock = Clock::new();
        let mut ctl = controller(Policy::Nominal);
        for _ in 0..500 {
            ctl.step(&StepInput {
                force: 10.0,
                ..StepInput::at(clock.tick())
            });
        }
        let before = ctl
            .step(&StepInput {
                force: 10.0,
                ..StepInput::at(clock.tick())
            })
            .applied
            .v;
        let r = ctl.step(&StepInput {
            force: f64::NAN,
            ..StepInput::at(clock.tick())
        });
        assert_eq!(r.stop, Some(StopReason::InvalidForce));
        assert!(r.applied.v < before && r.applied.v >= before - 1.0 * DT - 1e-12);
        // A cycle that starts before the previous one.
        let r = ctl.step(&StepInput {
            force: 10.0,
            ..StepInput::at(clock.at(0.0))
        });
        assert_eq!(r.stop, Some(StopReason::InvalidTimeStep));
        // Half a second after the previous good cycle.
        clock.cycles += 500;
        let r = ctl.step(&StepInput {
            force: 10.0,
            ..StepInput::at(clock.tick())
        });
        assert_eq!(r.stop, Some(StopReason::MissedDeadline));
        let r = ctl.step(&StepInput {
            force: 10.0,
            odometry: Odometry::Body(Twist::new(f64::INFINITY, 0.0)),
            ..StepInput::at(clock.tick())
        });
        assert_eq!(r.stop, Some(StopReason::InvalidOdometry));
        // The admittance restarts from the stopped state: no stored velocity jumps out.
        let r = ctl.step(&StepInput {
            force: 10.0,
            ..StepInput::at(clock.tick())
        });
        assert!(r.stop.is_none() && (r.applied.v - r.nominal.v).abs() < 1e-12);
    }

    #[test]
    fn wheel_commands_respect_the_wheel_limit_and_match_the_applied_twist() {
        let mut clock = Clock::new();
        let mut config = ControllerConfig {
            policy: Policy::Nominal,
            ..ControllerConfig::default()
        };
        config.drive.max_wheel_speed = 4.0;
        let mut ctl = Controller::new(config).unwrap();
        let mut last = StepReport::default();
        for _ in 0..3000 {
            last = ctl.step(&StepInput {
                force: 20.0,
                moment: 5.0,
                ..StepInput::at(clock.tick())
            });
        }
        assert!(last.wheel_scale < 1.0);
        assert!(last.wheels.left.abs().max(last.wheels.right.abs()) <= 4.0 + 1e-12);
        assert_eq!(ctl.drive().twist(last.wheels), last.applied);
        // Curvature of the nominal command is kept.
        assert!(
            (last.applied.omega / last.applied.v - last.nominal.omega / last.nominal.v).abs()
                < 1e-9
        );
    }

    /// Deterministic pseudo-random numbers, with occasional non-finite or huge values.
    struct Noise(u64);

    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }

        fn pick(&mut self, scale: f64) -> f64 {
            const SPECIALS: [f64; 6] =
                [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300, -1e300, 0.0];
            if self.uniform() > 0.98 {
                SPECIALS[(self.uniform().abs() * 5.99) as usize]
            } else {
                scale * self.uniform()
            }
        }
    }

    #[test]
    fn commands_stay_finite_and_within_limits_under_arbitrary_input() {
        let mut clock = Clock::new();
        let mut noise = Noise(99);
        for policy in [
            Policy::Nominal,
            Policy::Classical,
            Policy::Modified,
            Policy::Barrier,
        ] {
            let mut ctl = controller(policy);
            let limits = ctl.config().limits;
            let max_wheel = ctl.config().drive.max_wheel_speed;
            for k in 0..20_000u64 {
                // Stamps anywhere from 100 s before to 100 s after this cycle.
                let offset = noise.pick(100.0);
                let stamp = if offset.is_finite() && offset.abs() <= 100.0 {
                    clock.at(clock.cycles as f64 * DT + offset)
                } else {
                    clock.at(0.0)
                };
                let feet = (noise.uniform() > -0.9).then(|| FeetMeasurement {
                    x: noise.pick(1.0),
                    y: noise.pick(1.0),
                    sequence: k / 8 + u64::from(noise.uniform() > 0.99),
                    stamp,
                });
                let odometry = if noise.uniform() > 0.0 {
                    Odometry::Body(Twist::new(noise.pick(1.0), noise.pick(2.0)))
                } else {
                    Odometry::Wheels(crate::types::WheelSpeeds {
                        left: noise.pick(8.0),
                        right: noise.pick(8.0),
                    })
                };
                // Now and then a cycle that is late (up to a second) or starts before the last.
                let now = if noise.uniform() > 0.99 {
                    let jump = noise.pick(1.0);
                    if jump.is_finite() && jump.abs() <= 1.0 {
                        clock.cycles = (clock.cycles as f64 + 1000.0 * jump).max(0.0) as u64;
                    }
                    clock.at(clock.cycles as f64 * DT)
                } else {
                    clock.tick()
                };
                let input = StepInput {
                    now,
                    force: noise.pick(60.0),
                    moment: noise.pick(10.0),
                    feet,
                    odometry,
                };
                let r = ctl.step(&input);
                assert!(
                    r.applied.v.is_finite() && r.applied.omega.is_finite(),
                    "{policy:?} {r:?}"
                );
                assert!(r.applied.v.abs() <= limits.max_speed + 1e-12);
                assert!(r.applied.omega.abs() <= limits.max_yaw_rate + 1e-12);
                assert!(r.wheels.left.abs().max(r.wheels.right.abs()) <= max_wheel + 1e-9);
                assert!(r.nominal.v.is_finite() && r.nominal.omega.is_finite());
            }
        }
    }

    #[test]
    fn a_long_idle_never_produces_subnormal_numbers() {
        let clock = Clock::new();
        // Subnormals make every operation on them many times slower: a rollator parked for minutes
        // (forces exactly zero, everything decaying) must not drift into them. Fastest-decaying
        // admittance and 10 ms cycles, so ten virtual minutes take few steps.
        let mut config = ControllerConfig {
            policy: Policy::Modified,
            ..ControllerConfig::default()
        };
        config.admittance = crate::config::AdmittanceConfig {
            linear_mass: 10.0,
            linear_damping: 40.0,
            angular_inertia: 2.0,
            angular_damping: 20.0,
        };
        let mut ctl = Controller::new(config).unwrap();
        let dt = 0.01;
        let now = |k: u64| clock.at(k as f64 * dt);
        let at = |k: u64| Some(FeetMeasurement::new(-0.4, 0.05, k, now(k)));
        ctl.step(&StepInput {
            force: 5.0,
            moment: 1.0,
            feet: at(0),
            ..StepInput::at(now(0))
        });
        let normal_or_zero = |x: f64| x == 0.0 || x.is_normal();
        for k in 1..60_000u64 {
            let r = ctl.step(&StepInput {
                feet: at(k),
                ..StepInput::at(now(k))
            });
            let values = [
                r.nominal.v,
                r.nominal.omega,
                r.applied.v,
                r.applied.omega,
                r.human_velocity[0],
                r.human_velocity[1],
                r.h1.rate_measured,
                r.h1.rate_nominal,
            ];
            assert!(
                values.iter().all(|&x| normal_or_zero(x)),
                "cycle {k}: {values:?}"
            );
        }
    }

    #[test]
    fn config_errors_name_the_parameter() {
        let mut config = ControllerConfig::default();
        config.admittance.linear_mass = 5.0;
        let err = Controller::new(config).unwrap_err();
        assert_eq!(err.parameter, "admittance.linear_mass");
        assert!(err.to_string().contains("10..=30"), "{err}");
        let mut config = ControllerConfig::default();
        config.distance.d_max = 0.05;
        assert_eq!(config.validate().unwrap_err().parameter, "distance.d_max");
        let mut config = ControllerConfig::default();
        config.estimator.cutoff = f64::NAN;
        assert_eq!(config.validate().unwrap_err().parameter, "estimator.cutoff");
        assert!(ControllerConfig::default().validate().is_ok());
    }
}
