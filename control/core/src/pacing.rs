//! The controlled stop paced by the measured deceleration.
//!
//! A stop ramps the command to zero at `limits.stop_deceleration`, but the wheels do not follow
//! a ramp exactly: a drive's PI velocity loop lags the ramp's start and then catches up, which
//! slows the robot ~12-17 % harder than the ramp for a few tens of milliseconds (measured on the
//! emulated drives and in the fault matrix, `docs/faults.md`). The bound is on the robot's
//! deceleration, not on the command's, so the ramp is held back whenever the measured
//! deceleration over the last [`PACING_WINDOW`] reaches [`PACING_THRESHOLD`] of the bound:
//! while the wheels catch up, the command waits for them. With ideal odometry (the command
//! itself) the ramp runs at about the threshold's rate.

use serde::{Deserialize, Serialize};

use crate::types::Twist;

/// Window over which the measured deceleration is taken, s: long enough that the velocity
/// loop's millisecond ripple is not deceleration, short enough to catch the catch-up.
pub const PACING_WINDOW: f64 = 0.02;

/// Fraction of the stop's deceleration at which the ramp waits: the measurement is a cycle or
/// two old and the loop keeps decelerating for a few milliseconds after the command holds
/// (at 95 % the emulated drives still reached 101 % of the bound in the fault matrix).
pub const PACING_THRESHOLD: f64 = 0.9;

/// Measured speeds kept: 32 cycles cover the window down to 0.65 ms periods.
const CAPACITY: usize = 32;

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct MeasuredSpeed {
    /// Controller time (its elapsed seconds) of the cycle that took the measurement.
    at: f64,
    v: f64,
    omega: f64,
}

/// The last measured twists, and the ramp step they allow. Fixed size, no heap.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct StopPacer {
    samples: [MeasuredSpeed; CAPACITY],
    /// Index of the newest sample.
    newest: usize,
    len: usize,
}

impl StopPacer {
    /// Keeps the twist measured in the cycle at controller time `at` (seconds).
    pub(crate) fn record(&mut self, at: f64, measured: Twist) {
        self.newest = (self.newest + 1) % CAPACITY;
        self.samples[self.newest] = MeasuredSpeed {
            at,
            v: measured.v,
            omega: measured.omega,
        };
        self.len = (self.len + 1).min(CAPACITY);
    }

    /// The newest sample and the newest one at least [`PACING_WINDOW`] older, if kept.
    fn window(&self) -> Option<(MeasuredSpeed, MeasuredSpeed)> {
        let newest = self.samples[self.newest];
        (1..self.len)
            .map(|back| self.samples[(self.newest + CAPACITY - back) % CAPACITY])
            .find(|old| newest.at - old.at >= PACING_WINDOW - 1e-9)
            .map(|old| (newest, old))
    }

    /// The largest change toward zero of each axis of `command` this cycle: `deceleration * dt`,
    /// or zero while the measured deceleration of that axis (toward zero, in the command's
    /// direction) is at [`PACING_THRESHOLD`] of `deceleration` or more. Unpaced (always the full
    /// step) when `measured` is false: with stale odometry there is nothing to pace by.
    pub(crate) fn allowed_changes(
        &self,
        command: Twist,
        deceleration: [f64; 2],
        dt: f64,
        measured: bool,
    ) -> [f64; 2] {
        let full = [deceleration[0] * dt, deceleration[1] * dt];
        let Some((newest, old)) = self.window().filter(|_| measured) else {
            return full;
        };
        let span = newest.at - old.at;
        let measured_deceleration = |direction: f64, old: f64, new: f64| {
            // Positive when the speed moved toward zero from the command's side.
            direction.signum() * (old - new) / span
        };
        let decelerations = [
            measured_deceleration(command.v, old.v, newest.v),
            measured_deceleration(command.omega, old.omega, newest.omega),
        ];
        let mut allowed = full;
        for axis in 0..2 {
            if decelerations[axis] >= PACING_THRESHOLD * deceleration[axis] {
                allowed[axis] = 0.0;
            }
        }
        allowed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ramp_waits_while_the_wheels_decelerate_faster_than_the_threshold() {
        let mut pacer = StopPacer::default();
        let command = Twist::new(0.4, 0.0);
        // Measured speed falling at 1.2 m/s^2 over the last 25 ms.
        for k in 0..=25 {
            let t = k as f64 * 0.001;
            pacer.record(t, Twist::new(0.5 - 1.2 * t, 0.0));
        }
        let allowed = pacer.allowed_changes(command, [1.0, 2.0], 0.001, true);
        assert_eq!(
            allowed,
            [0.0, 0.002],
            "v waits, omega (not decelerating) ramps"
        );
        // Stale odometry: the plain ramp.
        assert_eq!(
            pacer.allowed_changes(command, [1.0, 2.0], 0.001, false),
            [0.001, 0.002]
        );
    }

    #[test]
    fn the_ramp_runs_while_the_wheels_lag_it() {
        let mut pacer = StopPacer::default();
        for k in 0..=25 {
            let t = k as f64 * 0.001;
            pacer.record(t, Twist::new(-0.5 + 0.5 * t, 0.3));
        }
        // Reversing at 0.5 m/s^2 toward zero, bound 1: keep ramping.
        let allowed = pacer.allowed_changes(Twist::new(-0.45, 0.2), [1.0, 2.0], 0.001, true);
        assert_eq!(allowed, [0.001, 0.002]);
    }

    #[test]
    fn too_short_a_history_does_not_pace() {
        let mut pacer = StopPacer::default();
        for k in 0..10 {
            let t = k as f64 * 0.001;
            pacer.record(t, Twist::new(0.5 - 5.0 * t, 0.0));
        }
        let allowed = pacer.allowed_changes(Twist::new(0.4, 0.0), [1.0, 2.0], 0.001, true);
        assert_eq!(allowed, [0.001, 0.002]);
    }
}
