//! JR3 six-axis force/torque sensors over CAN, as spoken by roboticslab-uc3m's open firmware
//! (`jr3-mbed-firmware-can`): codec, driver and the rollator's handle forces.
//!
//! # Running a sensor
//!
//! [`Jr3Driver`] is one sensor on any [`rollator_can::CanTransport`] (SocketCAN `can1`, or the
//! in-process bus in tests). [`Jr3Driver::initialise`] runs the firmware's start-up sequence
//! (ping, start streaming, read the full scales, let the filter settle, zero the offsets);
//! [`Jr3Driver::next_event`] then yields [`Jr3Event`]s: samples in SI units, staleness, reboots
//! (after which the driver initialises again by itself). Feed each side's newest sample into a
//! [`HandleForceEstimator`] to get the driving force and yaw moment for the controller.
//!
//! ```
//! use std::time::Duration;
//! use rollator_jr3::{Cutoff, Jr3Config, Jr3Driver, Jr3Event, NodeId, StreamMode};
//!
//! async fn stream<T: rollator_can::CanTransport>(bus: T) -> Result<(), rollator_jr3::Jr3Error> {
//!     let mode = StreamMode::Async { cutoff: Cutoff::from_hz(50.0).unwrap(), period: Duration::from_millis(1) };
//!     let mut sensor = Jr3Driver::new(bus, Jr3Config::new(NodeId::new(1).unwrap(), mode));
//!     sensor.initialise().await?; // ping, start, full scales, 100 ms, zero offsets
//!     loop {
//!         match sensor.next_event().await? {
//!             Jr3Event::Sample(s) => println!("{:.1} N forward", s.wrench.fx),
//!             Jr3Event::Stale { .. } => return sensor.stop().await, // controlled stop
//!             _ => {}
//!         }
//!     }
//! }
//! ```
//!
//! A failing CAN socket is a [`Jr3Error::Transport`] (its source is the transport's error); a
//! sensor that does not answer or answers wrongly is any other [`Jr3Error`] variant.
//!
//! # The pieces
//!
//! - [`Jr3Machine`]: the host side as an I/O-free [`rollator_time::Machine`] (`Input` and
//!   `Transmit` are CAN frames): init sequence, ACK timeouts, SYNC production, staleness,
//!   re-initialisation on BOOTUP. In sync mode it takes the bus's SYNC (0x080) too, to count
//!   lost pairs against: its transport must let 0x080 through (no acceptance filter, or one
//!   that passes it). [`Jr3Driver`] is this machine in
//!   [`rollator_can::MachineDriver`]; a simulated world may step the machine itself.
//! - The codec: every operation as a typed [`Command`] or [`Reply`], encoded to and decoded
//!   from [`rollator_can::CanFrame`]s ([`Command::encode`], [`decode_reply`]). The sensor's side
//!   (decoding commands, encoding replies) is behind the cargo feature `device`, which only the
//!   emulator enables.
//! - Samples: raw counts to SI ([`Wrench`], N and N m) with the [`FullScales`], saturation
//!   flags, FORCES/MOMENTS pairing by frame counter, lost pairs counted from the SYNCs left
//!   unanswered in sync mode and from the counter's steps otherwise ([`Pairer`],
//!   [`PairingStats::missed_pairs`], [`Scaler`]).
//! - [`HandleForceEstimator`]: the driving force and yaw moment (`F_h` of the controller) from
//!   the left and right handle sensors through their mounting geometry ([`SensorMount`]), with
//!   dead-band and hands-off.
//!
//! # Configuration
//!
//! [`Jr3Config`] (node id, stream mode, cutoff, timeouts) and [`HandleConfig`] (mounting
//! geometry, dead-bands) are `serde` types with unknown keys refused, for the robot's
//! configuration file; durations are written in milliseconds (`period_ms`), cutoffs in hertz
//! (`cutoff_hz`), rotations as roll/pitch/yaw or a matrix.

#![warn(missing_docs)]

mod codec;
mod driver;
mod duration_ms;
mod error;
mod handle;
mod machine;
mod sample;

pub use codec::{
    AckStatus, Command, Cutoff, DecodeError, InvalidCutoff, InvalidNodeId, NodeId, Op, RawTriple,
    Reply, SYNC_ID, decode_reply, sync_frame,
};
#[cfg(feature = "device")]
pub use codec::{HostMessage, decode_host_message};
pub use driver::Jr3Driver;
pub use error::Jr3Error;
pub use handle::{
    HandleConfig, HandleFault, HandleForceEstimator, HandleForces, Rotation, RotationError,
    SensorMount, Side,
};
pub use machine::{Jr3Config, Jr3Event, Jr3Machine, Phase, StreamMode, SyncSource};
pub use sample::{
    COUNTS_PER_FULL_SCALE, DEFAULT_NEAR_SATURATION, FullScales, Pairer, PairingStats,
    SENSOR_SAMPLE_PERIOD, Saturation, Scaler, Wrench, WrenchSample,
};
