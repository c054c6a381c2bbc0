//! A controller's whole state as data: [`Controller::saved`] serialises it with any serde
//! format, [`Controller::restore`] reads it back, and the restored controller steps exactly as
//! the saved one would have (the same bits out for the same inputs).
//!
//! The controller keeps [`Instant`]s (the previous cycle's start, the pose history, the feet
//! track), which have no number of their own: they are written as signed nanoseconds from an
//! *epoch* the caller chooses, and read back onto the epoch the reader chooses. The controller
//! only ever takes differences of its instants, so a state restored onto another epoch behaves
//! identically as long as its inputs are shifted the same way (the flight recorder writes every
//! stamp against one epoch; a replay reads them all onto one).
//!
//! Non-finite numbers are part of the state (a filter that has not run yet holds a NaN
//! period): use a format that keeps them (CBOR, bincode); JSON does not.
//!
//! ```
//! use std::time::{Duration, Instant};
//! use rollator_control::{Controller, ControllerConfig, StepInput};
//!
//! let mut controller = Controller::new(ControllerConfig::default())?;
//! let t0 = Instant::now();
//! for k in 0..10u64 {
//!     let mut input = StepInput::at(t0 + Duration::from_millis(k));
//!     input.force = 5.0;
//!     controller.step(&input);
//! }
//! let mut bytes = Vec::new();
//! ciborium::into_writer(&controller.saved(t0), &mut bytes)?;
//!
//! // Somewhere else, on another clock: the same state, one hour later.
//! let later = t0 + Duration::from_secs(3600);
//! let mut restored = Controller::restore(later, || ciborium::from_reader(&bytes[..]))?;
//! let mut next = StepInput::at(t0 + Duration::from_millis(10));
//! next.force = 5.0;
//! let mut shifted = next;
//! shifted.now = later + Duration::from_millis(10);
//! assert_eq!(controller.step(&next).applied, restored.step(&shifted).applied);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::cell::Cell;
use std::time::{Duration, Instant};

use serde::de::Error as _;
use serde::ser::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::admittance::Admittance;
use crate::config::ControllerConfig;
use crate::controller::Controller;
use crate::feet::FeetEstimator;
use crate::filter::Butterworth3;
use crate::kinematics::DiffDrive;
use crate::pacing::StopPacer;
use crate::policy::Switching;
use crate::supervisor::Supervisor;
use crate::types::Twist;

thread_local! {
    /// The epoch of the (de)serialisation running on this thread.
    static EPOCH: Cell<Option<Instant>> = const { Cell::new(None) };
}

/// Runs `f` with `epoch` as the epoch of every controller state it (de)serialises: how to read
/// a [`RestoredController`] that is part of a larger structure (restoring the previous epoch
/// afterwards, so nesting works). [`Controller::restore`] is this for one controller.
pub fn on_epoch<R>(epoch: Instant, f: impl FnOnce() -> R) -> R {
    struct Restore(Option<Instant>);
    impl Drop for Restore {
        fn drop(&mut self) {
            EPOCH.with(|e| e.set(self.0));
        }
    }
    let _restore = Restore(EPOCH.with(|e| e.replace(Some(epoch))));
    f()
}

const NO_EPOCH: &str =
    "a controller's instants need an epoch: use Controller::saved and Controller::restore";

/// `instant - epoch` in signed nanoseconds.
fn offset_ns(instant: Instant) -> Result<i64, &'static str> {
    let epoch = EPOCH.with(Cell::get).ok_or(NO_EPOCH)?;
    let (magnitude, sign) = match instant.checked_duration_since(epoch) {
        Some(after) => (after, 1),
        None => (epoch.duration_since(instant), -1),
    };
    i64::try_from(magnitude.as_nanos())
        .map(|n| sign * n)
        .map_err(|_| "an instant more than 292 years from the epoch")
}

fn from_offset_ns(ns: i64) -> Result<Instant, &'static str> {
    let epoch = EPOCH.with(Cell::get).ok_or(NO_EPOCH)?;
    let magnitude = Duration::from_nanos(ns.unsigned_abs());
    if ns >= 0 {
        epoch.checked_add(magnitude)
    } else {
        epoch.checked_sub(magnitude)
    }
    .ok_or("an instant the clock cannot represent")
}

/// One instant, as nanoseconds from the epoch.
#[derive(Clone, Copy)]
struct Stamp(Instant);

impl Serialize for Stamp {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_i64(offset_ns(self.0).map_err(S::Error::custom)?)
    }
}

impl<'de> Deserialize<'de> for Stamp {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let ns = i64::deserialize(d)?;
        from_offset_ns(ns).map(Stamp).map_err(D::Error::custom)
    }
}

/// `#[serde(with)]` for an [`Instant`].
pub(crate) mod stamp {
    use super::*;

    pub(crate) fn serialize<S: Serializer>(t: &Instant, s: S) -> Result<S::Ok, S::Error> {
        Stamp(*t).serialize(s)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Instant, D::Error> {
        Stamp::deserialize(d).map(|s| s.0)
    }
}

/// `#[serde(with)]` for an `Option<Instant>`.
pub(crate) mod optional_stamp {
    use super::*;

    pub(crate) fn serialize<S: Serializer>(t: &Option<Instant>, s: S) -> Result<S::Ok, S::Error> {
        t.map(Stamp).serialize(s)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<Instant>, D::Error> {
        Ok(Option::<Stamp>::deserialize(d)?.map(|s| s.0))
    }
}

/// `#[serde(with)]` for an `Option<(Instant, f64)>`.
pub(crate) mod optional_stamped_value {
    use super::*;

    pub(crate) fn serialize<S: Serializer>(
        t: &Option<(Instant, f64)>,
        s: S,
    ) -> Result<S::Ok, S::Error> {
        t.map(|(at, value)| (Stamp(at), value)).serialize(s)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<(Instant, f64)>, D::Error> {
        Ok(Option::<(Stamp, f64)>::deserialize(d)?.map(|(at, value)| (at.0, value)))
    }
}

/// `#[serde(with)]` for an array of any length (serde's own impls stop at 32).
pub(crate) mod array {
    use super::*;

    pub(crate) fn serialize<S: Serializer, T: Serialize, const N: usize>(
        a: &[T; N],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        s.collect_seq(a.iter())
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>, T: Deserialize<'de>, const N: usize>(
        d: D,
    ) -> Result<[T; N], D::Error> {
        let items = Vec::<T>::deserialize(d)?;
        let len = items.len();
        items
            .try_into()
            .map_err(|_| D::Error::invalid_length(len, &"the array's length"))
    }
}

/// `#[serde(with)]` for an array of `Option<Instant>` of any length.
pub(crate) mod stamp_array {
    use super::*;

    pub(crate) fn serialize<S: Serializer, const N: usize>(
        a: &[Option<Instant>; N],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        s.collect_seq(a.iter().map(|t| t.map(Stamp)))
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<[Option<Instant>; N], D::Error> {
        let items = Vec::<Option<Stamp>>::deserialize(d)?;
        let len = items.len();
        let items: Vec<Option<Instant>> = items.into_iter().map(|t| t.map(|s| s.0)).collect();
        items
            .try_into()
            .map_err(|_| D::Error::invalid_length(len, &"the array's length"))
    }
}

/// The controller's fields, borrowed for writing.
#[derive(Serialize)]
struct Fields<'a> {
    config: &'a ControllerConfig,
    admittance: &'a Admittance,
    drive: &'a DiffDrive,
    feet: &'a FeetEstimator,
    supervisor: &'a Supervisor<2, 2>,
    switching: &'a Switching,
    #[serde(with = "optional_stamp")]
    previous_now: Option<Instant>,
    elapsed: Duration,
    previous_nominal: Twist,
    previous_applied: Twist,
    nominal_rate: [Butterworth3; 2],
    distance_rate: Butterworth3,
    held_distance_rate: f64,
    #[serde(with = "optional_stamped_value")]
    last_measurement: Option<(Instant, f64)>,
    pacer: &'a StopPacer,
}

/// The controller's fields, owned for reading.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct OwnedFields {
    config: ControllerConfig,
    admittance: Admittance,
    drive: DiffDrive,
    feet: FeetEstimator,
    supervisor: Supervisor<2, 2>,
    switching: Switching,
    #[serde(with = "optional_stamp")]
    previous_now: Option<Instant>,
    elapsed: Duration,
    previous_nominal: Twist,
    previous_applied: Twist,
    nominal_rate: [Butterworth3; 2],
    distance_rate: Butterworth3,
    held_distance_rate: f64,
    #[serde(with = "optional_stamped_value")]
    last_measurement: Option<(Instant, f64)>,
    // Absent from states saved before the stop was paced: an empty history.
    #[serde(default)]
    pacer: StopPacer,
}

/// A controller's state ready to be serialised, its instants against `epoch`
/// ([`Controller::saved`]).
#[derive(Debug, Clone, Copy)]
pub struct SavedController<'a> {
    controller: &'a Controller,
    epoch: Instant,
}

impl Serialize for SavedController<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let c = self.controller;
        let fields = Fields {
            config: &c.config,
            admittance: &c.admittance,
            drive: &c.drive,
            feet: &c.feet,
            supervisor: &c.supervisor,
            switching: &c.switching,
            previous_now: c.previous_now,
            elapsed: c.elapsed,
            previous_nominal: c.previous_nominal,
            previous_applied: c.previous_applied,
            nominal_rate: c.nominal_rate,
            distance_rate: c.distance_rate,
            held_distance_rate: c.held_distance_rate,
            last_measurement: c.last_measurement,
            pacer: &c.pacer,
        };
        on_epoch(self.epoch, || fields.serialize(s))
    }
}

impl Controller {
    /// The whole state (configuration included) for a serde format, every instant written as
    /// nanoseconds from `epoch`. See the [module docs](crate::state).
    pub fn saved(&self, epoch: Instant) -> SavedController<'_> {
        SavedController {
            controller: self,
            epoch,
        }
    }

    /// A controller from a state written by [`Controller::saved`], its instants read onto
    /// `epoch`: `read` deserialises a [`RestoredController`] with any serde format (e.g.
    /// `|| ciborium::from_reader(bytes)`). The configuration is validated again.
    pub fn restore<E>(
        epoch: Instant,
        read: impl FnOnce() -> Result<RestoredController, E>,
    ) -> Result<Controller, E> {
        on_epoch(epoch, read).map(|r| r.0)
    }
}

/// A controller as [`Controller::restore`] reads it (deserialisable only inside it or
/// [`on_epoch`], where the epoch is known).
#[derive(Debug, Clone)]
pub struct RestoredController(Controller);

impl RestoredController {
    /// The controller.
    pub fn into_controller(self) -> Controller {
        self.0
    }
}

impl<'de> Deserialize<'de> for RestoredController {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let f = OwnedFields::deserialize(deserializer)?;
        f.config
            .validate()
            .map_err(|e| D::Error::custom(format_args!("the saved configuration: {e}")))?;
        Ok(RestoredController(Controller {
            config: f.config,
            admittance: f.admittance,
            drive: f.drive,
            feet: f.feet,
            supervisor: f.supervisor,
            switching: f.switching,
            previous_now: f.previous_now,
            elapsed: f.elapsed,
            previous_nominal: f.previous_nominal,
            previous_applied: f.previous_applied,
            nominal_rate: f.nominal_rate,
            distance_rate: f.distance_rate,
            held_distance_rate: f.held_distance_rate,
            last_measurement: f.last_measurement,
            pacer: f.pacer,
        }))
    }
}
