//! Admittance control supervised by invariance control for an active rollator: pure,
//! allocation-free per step.
//!
//! This crate is the control core of the rollator, after Invariance Control for safe human-robot
//! interaction with a mobility assistive robot (BioRob 2014; reference copy in
//! `shared/reference/paper-invariance-control-rollator.txt`). The user pushes the handles; a
//! mass-damper **admittance** turns the force along the heading and the moment about the vertical
//! axis into a nominal velocity (eqs. 16-17). An **invariance supervisor** watches the distance
//! between the robot and the midpoint of the user's feet and corrects the velocity with the
//! smallest change that keeps `d_min <= d <= d_max` (eqs. 18-21): not too far (forward fall) and
//! not too close (collision). The result goes through the differential-drive kinematics
//! (eq. 15) to wheel speed commands.
//!
//! # Where to start
//! * [`ControllerConfig`] (defaults, `validate()`), [`Policy`] (nominal, classical eq. 20,
//!   modified eq. 21, and the smooth [`Policy::Barrier`]).
//! * [`Controller::new`], then [`Controller::step`] once per control cycle with a
//!   [`StepInput`]: the cycle's instant, the handle force and moment, the latest feet
//!   measurement (with its scan's stamp) and the measured wheel velocities. It returns a
//!   [`StepReport`] with nominal, corrective and applied velocities, wheel commands,
//!   per-constraint values, rates and modes, the feet estimate and conflict/stop flags.
//! * The general invariance supervisor is usable on its own: [`Supervisor`] with
//!   [`ConstraintRow`]s (any number of constraints of any relative degree up to
//!   [`MAX_RELATIVE_DEGREE`], fixed capacity); so is the real-clock [`Butterworth3`] filter.
//!
//! Frames and signs: robot frame at the rear-axle midpoint, `x` forward, `y` left; the feet are
//! behind the robot (negative `x`). Time: every stamp is a [`std::time::Instant`]; the controller
//! takes the period of each cycle from successive [`StepInput::now`]s.
//!
//! # Design decisions
//! * **The supervisor knows its delays.** A feet measurement is 10 ms old or more when it
//!   arrives (and up to 100 ms more between scans of a 10 Hz laser). The controller integrates
//!   its own odometry into a pose, keeps the last second of poses, places each measurement
//!   where the robot was at its stamp, filters the feet position there (a Kalman filter with a
//!   manoeuvre test: the user may stop dead) and predicts it to the cycle's instant with the
//!   tracked feet velocity.
//! * **The supervisor knows its legs** (the wheels'). The drives' velocity loops follow a
//!   command as a first-order lag (`drive.velocity_time_constant`); the measured wheel
//!   velocities are state, and the distance constraints get their true relative degree 2 with
//!   respect to the command. The rows follow the paper's eqs. (8)-(13) with `r_i = 2` and the
//!   invariance function `Phi_i = dh_i/dt + lambda h_i`, whose invariant set keeps `h_i <= 0`;
//!   with a zero time constant they are the paper's relative-degree-one rows.
//! * **Robust bounds.** The distance bounds are tightened by `estimator.confidence` standard
//!   deviations of the feet estimate, so the band holds for every feet position the estimate
//!   does not rule out (a few millimetres with the paper's 120 Hz and 5 mm noise).
//! * **Sampled-time switching.** The corrective target is `dPhi_i/dt = -k max(Phi_i, 0)`
//!   (`supervisor.recovery_rate`): hold the boundary, bring an overshoot back inside. The
//!   modified policy (eq. 21) is realised with memory: once corrective, a row hands back only
//!   under eq. 21's release conditions, or when the state is inside *and* the nominal input
//!   points inward; a state dipping just inside the boundary does not hand back to a nominal
//!   input that drives it straight out again (that is the chattering of eq. 20).
//! * **Filters for a real clock.** The paper's third-order Butterworth filters (the measured
//!   output rate, the nominal input's rate of change in eq. 21) integrate the measured period
//!   of each cycle, so wake-up jitter and skipped periods do not distort them.
//! * **Conflicts** (constraints that cannot be kept together, need an input beyond the speed
//!   limits, or cannot be influenced at all, e.g. feet beside the axle) are resolved by priority,
//!   collision (`h2`) first, and flagged; by default the controller then stops
//!   ([`ConflictResponse`]): once a constraint cannot be kept we no longer know the user is
//!   safe, and for this robot stopping is the action that is safe for both a fall and a collision.
//! * The corrective input is not acceleration-limited (a correction acts at once); speed, yaw-rate
//!   and wheel speed limits still apply to it.
//!
//! # Safety behaviour
//! No feet measurement, a stale one (`estimator.feet_timeout`), a bad time step, a missed
//! deadline, non-finite inputs, or conflicting constraints lead to a controlled stop
//! (deceleration ramp), reported in [`StepReport::stop`]. The stop is not latched; the layer
//! above decides whether to latch it.
//!
//! # Example
//! ```
//! use std::time::{Duration, Instant};
//!
//! use rollator_control::{
//!     Controller, ControllerConfig, FeetMeasurement, Odometry, Policy, StepInput, Twist,
//! };
//!
//! let mut config = ControllerConfig::default();
//! config.policy = Policy::Modified;
//! let mut controller = Controller::new(config)?;
//!
//! // One second of a 10 N push; the user walks along 0.4 m behind the axle.
//! let start = Instant::now();
//! let mut applied = Twist::default();
//! for k in 0..1000u32 {
//!     // The cycle's start: on the robot the control thread's clock, here 1 ms steps.
//!     let now = start + Duration::from_millis(k.into());
//!     // The tracker updates at ~120 Hz (every 8 cycles here): pass the latest sample until a
//!     // new one comes. Its stamp is the scan's time.
//!     let sample = k / 8;
//!     let stamp = start + Duration::from_millis((sample * 8).into());
//!     let feet = FeetMeasurement::new(-0.4, 0.0, sample.into(), stamp);
//!     let report = controller.step(&StepInput {
//!         now,
//!         force: 10.0,
//!         moment: 0.0,
//!         feet: Some(feet),
//!         odometry: Odometry::Body(applied), // measured robot twist (ideal here)
//!     });
//!     applied = report.applied;
//!     if k == 999 {
//!         // Inside the bounds: the push is followed (v tends to F/D = 0.25 m/s).
//!         assert!(report.applied.v > 0.2 && report.stop.is_none());
//!         println!("wheels {:?} rad/s, h1 = {:.3} m^2", report.wheels, report.h1.h);
//!     }
//! }
//! # Ok::<(), rollator_control::ConfigError>(())
//! ```

#![warn(missing_docs)]

mod admittance;
mod config;
mod constraints;
mod controller;
mod feet;
mod filter;
mod kinematics;
pub mod pacing;
mod policy;
pub mod state;
mod supervisor;
mod types;

pub use config::{
    AdmittanceConfig, ConfigError, ConflictResponse, ControllerConfig, DistanceLimits,
    DriveGeometry, EstimatorConfig, MotionLimits, Policy, RESPONSE_PER_TIME_CONSTANT,
    SupervisorConfig, admittance_ranges,
};
pub use controller::Controller;
pub use filter::Butterworth3;
pub use kinematics::DiffDrive;
pub use state::{RestoredController, SavedController};
pub use supervisor::{ConstraintRow, Correction, MAX_CONSTRAINTS, MAX_RELATIVE_DEGREE, Supervisor};
pub use types::{
    ConstraintMode, ConstraintReport, FeetMeasurement, Odometry, StepInput, StepReport, StopReason,
    Twist, WheelSpeeds,
};
