//! The controlled stop paced by the measured deceleration.
//!
//! A stop ramps the command to zero at `limits.stop_deceleration`, but the wheels do not follow
//! a ramp exactly: a drive's PI velocity loop lags the ramp's start and then catches up, which
//! slows the robot ~12-17 % harder than the ramp for a few tens of milliseconds (measured on the
//! emulated drives and in the fault matrix, `docs/faults.md`). The bound is on the robot's
//! deceleration, not on the command's, so the ramp waits while the wheels catch up: while an
//! axis's measured speed is behind the command by more than [`PACING_LAG`] and less than
//! [`PACING_MAX_LAG`] of ramp, and its measured deceleration over the last [`PACING_WINDOW`] is
//! at [`PACING_THRESHOLD`] of the bound or more. Wheels that follow the command closely (or
//! ideal odometry, the command itself) are never held back, nor are wheels far behind it (a
//! user pushing against the stop): the ramp then runs at the full deceleration, as without
//! pacing.

use serde::{Deserialize, Serialize};

use crate::types::Twist;

/// Window over which the measured deceleration is taken, s: long enough that the velocity
/// loop's millisecond ripple is not deceleration, short enough to catch the catch-up.
pub const PACING_WINDOW: f64 = 0.02;

/// Fraction of the stop's deceleration at which the ramp waits: the measurement is a cycle or
/// two old and the loop keeps decelerating for a few milliseconds after the command holds
/// (at 95 % the emulated drives still reached 101 % of the bound in the fault matrix).
pub const PACING_THRESHOLD: f64 = 0.9;

/// How far behind the command (in time of ramp) the wheels must be for the ramp to wait: a
/// measurement of ideal wheels is the command itself (no lag); a PI loop catching up is 1 to 20
/// ms behind (at 1.5 ms the catch-up at the ramp's end reached 101 % of the bound).
pub const PACING_LAG: f64 = 0.0005;

/// The most the wheels may be behind the command (in time of ramp) for the ramp to wait: a
/// PI velocity loop's own lag behind a ramp peaks at about 20 ms of it; wheels further behind
/// are held back by something else (a user pushing against the stop, the current limit), will
/// not overtake the command, and waiting for them would only lengthen the stop (the forward
/// fall: 90 mm/s behind at 1 m/s^2).
pub const PACING_MAX_LAG: f64 = 0.05;

/// Cycles kept: 32 cover the window down to 0.65 ms periods.
const CAPACITY: usize = 32;

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct PacedCycle {
    /// Controller time (its elapsed seconds) of the cycle.
    at: f64,
    /// The twist measured in the cycle.
    measured: Twist,
}

/// The last cycles' measured twists, and the ramp step they allow. Fixed size, no heap.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct StopPacer {
    cycles: [PacedCycle; CAPACITY],
    /// Index of the newest cycle.
    newest: usize,
    len: usize,
}

impl StopPacer {
    /// A new cycle at controller time `at` (seconds) that measured `measured`.
    pub(crate) fn record(&mut self, at: f64, measured: Twist) {
        self.newest = (self.newest + 1) % CAPACITY;
        self.cycles[self.newest] = PacedCycle { at, measured };
        self.len = (self.len + 1).min(CAPACITY);
    }

    fn back(&self, cycles: usize) -> PacedCycle {
        self.cycles[(self.newest + CAPACITY - cycles) % CAPACITY]
    }

    /// How many cycles back the newest cycle at least [`PACING_WINDOW`] older is, if that one
    /// and the cycle before it are kept.
    fn window(&self) -> Option<usize> {
        let now = self.back(0).at;
        (1..self.len.saturating_sub(1))
            .find(|&back| now - self.back(back).at >= PACING_WINDOW - 1e-9)
    }

    /// The largest change toward zero of each axis of `command` (the twist sent last cycle)
    /// this cycle: `deceleration * dt`, or zero while that axis is paced (see the module
    /// docs). Unpaced (always the full step) when
    /// `measured` is false: with stale odometry there is nothing to pace by.
    pub(crate) fn allowed_changes(
        &self,
        command: Twist,
        deceleration: [f64; 2],
        dt: f64,
        measured: bool,
    ) -> [f64; 2] {
        let full = [deceleration[0] * dt, deceleration[1] * dt];
        let Some(back) = self.window().filter(|_| measured) else {
            return full;
        };
        let (newest, old) = (self.back(0), self.back(back));
        let span = newest.at - old.at;
        let axis = |t: Twist, i: usize| if i == 0 { t.v } else { t.omega };
        let mut allowed = full;
        for (i, step) in allowed.iter_mut().enumerate() {
            // Toward zero from the command's side is positive.
            let direction = axis(command, i).signum();
            let measured_deceleration =
                direction * (axis(old.measured, i) - axis(newest.measured, i)) / span;
            // The measurement against the command sent before it.
            let lag_now = direction * (axis(newest.measured, i) - axis(command, i));
            if measured_deceleration >= PACING_THRESHOLD * deceleration[i]
                && lag_now > PACING_LAG * deceleration[i]
                && lag_now < PACING_MAX_LAG * deceleration[i]
            {
                *step = 0.0;
            }
        }
        allowed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Cycles of 1 ms from t = 0 that measured `measured(t)` (and a steady yaw rate).
    fn pacer(cycles: usize, measured: impl Fn(f64) -> f64) -> StopPacer {
        let mut pacer = StopPacer::default();
        for k in 0..cycles {
            let t = k as f64 * 0.001;
            pacer.record(t, Twist::new(measured(t), 0.3));
        }
        pacer
    }

    #[test]
    fn the_ramp_waits_while_the_wheels_catch_up_faster_than_the_threshold() {
        // The command ramped at 1 m/s^2; the wheel, 30 mm/s behind it 20 ms ago, decelerates at
        // 1.2 m/s^2 and is 26 mm/s behind now.
        let p = pacer(26, |t| 0.53 - 1.2 * t);
        // The twist sent last cycle (t = 24 ms).
        let command = Twist::new(0.5 - 0.024, 0.3);
        let allowed = p.allowed_changes(command, [1.0, 2.0], 0.001, true);
        assert_eq!(allowed, [0.0, 0.002], "v waits, omega (steady) ramps");
        // Stale odometry: the plain ramp.
        assert_eq!(
            p.allowed_changes(command, [1.0, 2.0], 0.001, false),
            [0.001, 0.002]
        );
    }

    #[test]
    fn wheels_that_follow_the_ramp_closely_are_not_held_back() {
        // Ideal odometry: the measurement is last cycle's command, ramping at the limit.
        let p = pacer(26, |t| 0.5 - 1.0 * (t - 0.001));
        let allowed = p.allowed_changes(Twist::new(0.5 - 0.024, 0.3), [1.0, 2.0], 0.001, true);
        assert_eq!(allowed, [0.001, 0.002]);
    }

    #[test]
    fn wheels_far_behind_the_command_are_not_held_back() {
        // Pushed against the stop: 90 mm/s behind the command, decelerating as fast as it.
        let p = pacer(26, |t| 0.59 - 1.0 * t);
        let allowed = p.allowed_changes(Twist::new(0.5 - 0.024, 0.3), [1.0, 2.0], 0.001, true);
        assert_eq!(allowed, [0.001, 0.002]);
    }

    #[test]
    fn too_short_a_history_does_not_pace() {
        let p = pacer(10, |t| 0.53 - 5.0 * t);
        let allowed = p.allowed_changes(Twist::new(0.49, 0.3), [1.0, 2.0], 0.001, true);
        assert_eq!(allowed, [0.001, 0.002]);
    }
}
