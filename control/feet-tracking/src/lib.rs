//! Finds the two legs of the user in a laser scan and tracks the feet midpoint.
//!
//! The rollator's rear laser looks backwards at the user's shins. The invariance supervisor
//! needs the midpoint of the user's feet `(x_h, y_h)` and its distance `d` to the robot (eq. 18
//! of the invariance-control paper) in every control cycle; this crate turns each scan into
//! that midpoint:
//!
//! 1. valid readings become points in the robot frame ([`LaserPose`] says where the laser is);
//! 2. points are split into segments at range jumps and gaps of invalid readings;
//! 3. segments of leg size get a circle fitted: geometric Gauss-Newton with a prior on the leg
//!    radius ([`FeetTrackerConfig::leg_radius_m`]), refined on the range residuals along each
//!    ray (the laser's noise is along the ray; this removes most of the bias a geometric fit
//!    has on short noisy arcs); plausible circles inside the region of interest are
//!    [`LegDetection`]s, with the width of their silhouette;
//! 4. legs are not all 55 mm circles (35-90 mm, often elliptical): each tracked leg learns its
//!    silhouette half-width and its depth along the line of sight from the scans where it was
//!    seen whole (the range profile of its visible side), and every scan places the leg's
//!    centre by that learnt shape rather than by the circle's curvature, which for a leg 1.3
//!    times deeper than wide is 15-35 mm off;
//! 5. a new track starts from the pair of legs nearest the nominal user position; afterwards
//!    detections are matched to the two tracked legs inside a gate (global nearest neighbour,
//!    left and right never swap), each leg and the midpoint run a Kalman filter (constant
//!    velocity for the midpoint, which also gives its velocity);
//! 6. with one leg hidden the other is coasted on its filter (its velocity decaying, kept
//!    inside the region) and picked up again by pairing when it reappears; after too long
//!    without legs, or with one leg only, the track is reported [`TrackStatus::Lost`].
//!
//! Measured on emulated URG-04LX scans (10 mm noise): midpoint error 1-3 mm mean for a
//! standing user at 0.3-0.8 m, 4 mm for a user walking at 0.8 m/s; round legs of 35-90 mm
//! 1.3-6 mm; elliptical legs in `docs/simulation.md`
//! (`cargo run --release -p rollator-feet-tracking --example accuracy [-- --shapes]`).
//!
//! Start at [`FeetTracker::update`]. The input is a borrowed [`ScanView`] (ranges in metres or
//! in SCIP millimetres, with their angles), so no laser driver is needed to use it; the
//! tracker owns its scratch buffers and does not allocate per scan once they have grown.
//!
//! ```
//! use rollator_feet_tracking::{FeetTracker, FeetTrackerConfig, Ranges, ScanView, TrackStatus};
//!
//! // A synthetic scan from a laser at the origin looking backwards (yaw = pi, the default):
//! // two legs of radius 55 mm centred 0.5 m behind the robot, 0.2 m apart.
//! let increment = std::f64::consts::TAU / 1024.0;
//! let first = -340.0 * increment;
//! let ranges: Vec<f64> = (0..682)
//!     .map(|i| {
//!         let angle = std::f64::consts::PI + first + i as f64 * increment;
//!         let (dx, dy) = (angle.cos(), angle.sin());
//!         [0.1, -0.1]
//!             .iter()
//!             .filter_map(|&leg_y| {
//!                 // Ray-circle intersection with the leg centred at (-0.5, leg_y).
//!                 let b = dx * 0.5 - dy * leg_y;
//!                 let c = 0.25 + leg_y * leg_y - 0.055 * 0.055;
//!                 let disc = b * b - c;
//!                 (disc >= 0.0).then(|| -b - disc.sqrt()).filter(|t| *t > 0.0)
//!             })
//!             .fold(f64::NAN, f64::min)
//!     })
//!     .collect();
//! let mut tracker = FeetTracker::new(FeetTrackerConfig::default(), 682)?;
//! let estimate = tracker.update(&ScanView::uniform(0.0, Ranges::Metres(&ranges), first, increment))?;
//! assert_eq!(estimate.status, TrackStatus::Tracking);
//! let midpoint = estimate.midpoint.expect("both legs seen");
//! assert!((midpoint.x_m + 0.5).abs() < 0.002 && midpoint.y_m.abs() < 0.002);
//! assert!((midpoint.distance_m - 0.5).abs() < 0.002);
//! # Ok::<(), rollator_feet_tracking::FeetTrackingError>(())
//! ```

#![warn(missing_docs)]

mod config;
mod detect;
mod kalman;
mod scan;
mod shape;
mod tracker;

pub use config::{FeetTrackerConfig, LaserPose, Region};
pub use detect::LegDetection;
pub use scan::{Angles, Ranges, ScanView};
pub use tracker::{FeetEstimate, FeetMidpoint, FeetTracker, TrackStatus, TrackedLeg};

/// Everything that can go wrong in this crate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeetTrackingError {
    /// A configuration value is unusable.
    #[error("feet tracking config key `{key}`: {reason}")]
    Config {
        /// The key, as in the config file (e.g. `leg_gate_m`).
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The scan's time is not finite or not after the previous scan's.
    #[error(
        "scan time {time_s} s is not finite or not after the previous scan at {previous_s:?} s"
    )]
    BadTime {
        /// The offending scan time.
        time_s: f64,
        /// The previous scan's time, if any.
        previous_s: Option<f64>,
    },
    /// Per-reading angles do not match the ranges.
    #[error("scan has {ranges} ranges but {angles} angles")]
    ScanShape {
        /// Number of ranges.
        ranges: usize,
        /// Number of angles.
        angles: usize,
    },
}
