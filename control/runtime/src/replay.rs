//! The cycles again, offline: from a [`CycleSnapshot`] and the [`CycleRecord`]s that followed
//! it, the controller is stepped on each recorded input and the runtime's command rule applied,
//! which reproduces every recorded report and wheel command bit for bit (the controller and
//! the rule are deterministic; the records carry everything else the cycle decided: whether it
//! followed the controller, and where it reset it).

use std::time::Instant;

use rollator_control::{StepReport, Twist, WheelSpeeds};

use crate::cycle::{CycleSnapshot, command_after_step};
use crate::samples::{CycleRecord, ResetPoint};

/// One cycle stepped again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayedCycle {
    /// The cycle number replayed.
    pub cycle: u64,
    /// The controller's report for the recorded input.
    pub report: StepReport,
    /// The wheel command the runtime would send.
    pub command: WheelSpeeds,
}

/// Where a replayed cycle differs from its record.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayMismatch {
    /// The records do not follow each other (a record was lost, or the replay started from a
    /// snapshot of another cycle).
    #[error("cycle {got} follows cycle {previous}: records are missing in between")]
    Gap {
        /// The cycle replayed last (or the snapshot's).
        previous: u64,
        /// The record given.
        got: u64,
    },
    /// The controller's report differs.
    #[error(
        "cycle {cycle}: the controller's report differs: recorded {recorded:?}, replayed {replayed:?}"
    )]
    Report {
        /// The cycle.
        cycle: u64,
        /// In the record.
        recorded: Box<StepReport>,
        /// Stepped again.
        replayed: Box<StepReport>,
    },
    /// The wheel command differs.
    #[error(
        "cycle {cycle}: the wheel command differs: recorded {recorded:?}, replayed {replayed:?}"
    )]
    Command {
        /// The cycle.
        cycle: u64,
        /// In the record.
        recorded: WheelSpeeds,
        /// Stepped again.
        replayed: WheelSpeeds,
    },
}

/// Steps a controller again through recorded cycles; see the module docs.
#[derive(Debug, Clone)]
pub struct CycleReplay {
    snapshot: CycleSnapshot,
}

impl CycleReplay {
    /// Starts after the snapshot's cycle.
    pub fn new(snapshot: CycleSnapshot) -> Self {
        CycleReplay { snapshot }
    }

    /// The last cycle stepped (the snapshot's before the first [`CycleReplay::step`]).
    pub fn cycle(&self) -> u64 {
        self.snapshot.cycle
    }

    /// The state now, as a snapshot after [`CycleReplay::cycle`].
    pub fn snapshot(&self) -> &CycleSnapshot {
        &self.snapshot
    }

    /// Steps the next cycle on `record`'s input, as the control cycle did.
    pub fn step(&mut self, record: &CycleRecord) -> Result<ReplayedCycle, ReplayMismatch> {
        let s = &mut self.snapshot;
        if record.cycle != s.cycle + 1 {
            return Err(ReplayMismatch::Gap {
                previous: s.cycle,
                got: record.cycle,
            });
        }
        let start: Instant = record.input.now;
        let dt = match s.previous_start {
            Some(previous) => start.saturating_duration_since(previous).as_secs_f64(),
            None => s.controller.config().control_period,
        };
        s.previous_start = Some(start);
        if record.controller_reset == Some(ResetPoint::BeforeStep) {
            s.controller.reset();
        }
        let report = s.controller.step(&record.input);
        let (twist, command): (Twist, WheelSpeeds) = command_after_step(
            &s.controller,
            &report,
            record.followed,
            s.last_command,
            dt,
            !record.stale.odometry,
        );
        s.last_command = twist;
        if record.controller_reset == Some(ResetPoint::AfterStep) {
            s.controller.reset();
        }
        s.cycle = record.cycle;
        s.state = record.state;
        Ok(ReplayedCycle {
            cycle: record.cycle,
            report,
            command,
        })
    }

    /// [`CycleReplay::step`], then checks the result against the record, bit for bit (every
    /// float of the report and the command compared by its bits: NaN equals NaN, 0.0 does not
    /// equal -0.0).
    pub fn step_and_check(
        &mut self,
        record: &CycleRecord,
    ) -> Result<ReplayedCycle, ReplayMismatch> {
        let replayed = self.step(record)?;
        if !same_report(&replayed.report, &record.report) {
            return Err(ReplayMismatch::Report {
                cycle: record.cycle,
                recorded: Box::new(record.report),
                replayed: Box::new(replayed.report),
            });
        }
        if !same_wheels(replayed.command, record.command) {
            return Err(ReplayMismatch::Command {
                cycle: record.cycle,
                recorded: record.command,
                replayed: replayed.command,
            });
        }
        Ok(replayed)
    }
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn same_twist(a: Twist, b: Twist) -> bool {
    same(a.v, b.v) && same(a.omega, b.omega)
}

fn same_wheels(a: WheelSpeeds, b: WheelSpeeds) -> bool {
    same(a.left, b.left) && same(a.right, b.right)
}

fn same_constraint(
    a: &rollator_control::ConstraintReport,
    b: &rollator_control::ConstraintReport,
) -> bool {
    same(a.h, b.h)
        && same(a.phi, b.phi)
        && same(a.rate, b.rate)
        && same(a.rate_nominal, b.rate_nominal)
        && same(a.rate_applied, b.rate_applied)
        && same(a.rate_measured, b.rate_measured)
        && same_twist(a.corrective, b.corrective)
        && a.mode == b.mode
        && a.dropped == b.dropped
}

fn same_option<T: Copy>(a: Option<T>, b: Option<T>, eq: impl Fn(T, T) -> bool) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(a), Some(b)) => eq(a, b),
        _ => false,
    }
}

/// Every field of two reports, floats by their bits.
pub fn same_report(a: &StepReport, b: &StepReport) -> bool {
    // Destructured so that a new field of the report cannot be forgotten here.
    let StepReport {
        elapsed,
        period,
        nominal,
        corrective,
        applied,
        wheels,
        h1,
        h2,
        feet,
        distance,
        feet_age,
        distance_margin,
        human_velocity,
        conflict,
        stop,
        wheel_scale,
    } = a;
    *elapsed == b.elapsed
        && same(*period, b.period)
        && same_twist(*nominal, b.nominal)
        && same_twist(*corrective, b.corrective)
        && same_twist(*applied, b.applied)
        && same_wheels(*wheels, b.wheels)
        && same_constraint(h1, &b.h1)
        && same_constraint(h2, &b.h2)
        && same_option(*feet, b.feet, |x, y| same(x[0], y[0]) && same(x[1], y[1]))
        && same_option(*distance, b.distance, same)
        && *feet_age == b.feet_age
        && same(*distance_margin, b.distance_margin)
        && same(human_velocity[0], b.human_velocity[0])
        && same(human_velocity[1], b.human_velocity[1])
        && *conflict == b.conflict
        && same(*wheel_scale, b.wheel_scale)
        && *stop == b.stop
}
