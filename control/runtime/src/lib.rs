//! The hard-deadline control thread of the rollator.
//!
//! The drivers (JR3 handle forces, feet tracker, wheel drive feedback) run on an async runtime;
//! the controller ([`rollator_control::Controller`]) runs here, once per period on one thread
//! with `SCHED_FIFO` priority, locked memory, a pre-faulted stack and a CPU idle-latency
//! request, woken on absolute `CLOCK_MONOTONIC` deadlines (1 kHz by default). Right after the
//! controller, *on the same thread*, a [`CycleSink`] given by the application sends the
//! command (the robot program's sink writes SYNC and the drives' RPDOs without blocking), so
//! one clock owns the cycle. The two sides meet only in lock-free, allocation-free structures:
//! "latest value" triple buffers for the inputs and outputs, and a bounded ring of
//! [`CycleRecord`]s that [`DiagnosticsLog`] drains and logs elsewhere. The cycle itself never
//! allocates, locks, blocks or logs (a counting-allocator test runs the real thread with a
//! sink and counts zero heap calls).
//!
//! # Example
//! ```
//! use rollator_control::{Controller, ControllerConfig, Odometry};
//! use rollator_runtime::{
//!     ControlCycle, CycleConfig, CycleSink, DiagnosticsLog, HandleSample, OdometrySample,
//!     RealtimeConfig, ThreadConfig, WheelCommand, spawn,
//! };
//! use rollator_time::Instant;
//!
//! /// Where the robot program writes SYNC and the RPDOs; here it keeps the last command.
//! #[derive(Debug, Default)]
//! struct LastCommand(Option<WheelCommand>);
//!
//! impl CycleSink for LastCommand {
//!     fn after_cycle(&mut self, command: &WheelCommand, _now: Instant) {
//!         self.0 = Some(*command);
//!     }
//! }
//!
//! let controller = Controller::new(ControllerConfig::default())?;
//! let cycle_config = CycleConfig { feet_timeout: None, ..CycleConfig::default() };
//! let (cycle, mut driver) = ControlCycle::new(controller, cycle_config)?;
//! let realtime = RealtimeConfig { allow_non_realtime: true, ..RealtimeConfig::default() };
//! let config = ThreadConfig { realtime, on_start: None, on_stop: None };
//! let thread = spawn(cycle, LastCommand::default(), config)?;
//! println!("SCHED_FIFO: {:?}", thread.realtime().fifo_priority);
//!
//! // Driver side (normally async tasks): publish samples as they arrive.
//! let now = Instant::now();
//! driver.handle.publish(HandleSample { force: 5.0, moment: 0.0, stamp: now });
//! driver.odometry.publish(OdometrySample { odometry: Odometry::default(), stamp: now });
//! // Not armed yet: the command is zero whatever the force.
//! if let Some(command) = driver.commands.read() {
//!     assert_eq!(command.wheels.left, 0.0);
//!     assert!(!command.motion_enabled);
//! }
//! thread.control().arm();
//! // Drain and log diagnostics off the real-time thread (periodically, in a real program).
//! let mut log = DiagnosticsLog::new(driver.diagnostics);
//! log.drain();
//! let (cycle, sink) = thread.shutdown()?;
//! log.drain();
//! println!("max wake-up latency: {:?}", log.stats().max_lateness);
//! println!("overruns: {}, last command: {:?}", cycle.overruns(), sink.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Where to start
//! * [`ControlCycle::new`] wraps a controller and hands out the [`DriverSide`]: publishers for
//!   [`HandleSample`], [`FeetSample`], [`OdometrySample`] (stamped with [`std::time::Instant`]s
//!   on the cycle's clock), readers of the latest [`WheelCommand`] and [`CycleReport`], the
//!   diagnostics ring, and the [`RuntimeControl`].
//! * [`spawn`] starts the cycle and a sink on the real-time thread ([`ThreadConfig`],
//!   [`RealtimeConfig`]); [`ControlThread::shutdown`] joins it and gives both back.
//! * `run_on_tokio` (feature `tokio`) runs the same cycle and sink as a task on tokio's clock:
//!   the simulator's virtual time, where a paused runtime runs the whole program.
//! * Tests drive [`ControlCycle::run`] directly with a `rollator_time::ManualClock`.
//!
//! # Safety policy
//! * **Arming.** After start-up the state is [`RuntimeState::Disarmed`] and the commands are
//!   zero. [`RuntimeControl::arm`] (the safety monitor calls it once the user is ready) resets
//!   the controller to rest and starts following it.
//! * **Sticky stops.** [`RuntimeControl::disarm`] ramps to zero and disarms;
//!   [`RuntimeControl::fault_stop`] ramps to zero and latches with the application's
//!   [`FaultCode`]. Requests are flags that accumulate until the next cycle takes them, and
//!   stops win: a disarm followed by an arm, or a fault followed by a clear and an arm, in the
//!   same period never leaves the robot moving. See [`RuntimeControl`] for the precedence.
//! * **Stale inputs.** A handle sample older than [`CycleConfig::handle_timeout`], an odometry
//!   sample older than [`CycleConfig::odometry_timeout`] or (if required) a feet sample older
//!   than [`CycleConfig::feet_timeout`], or one never received, starts a controlled stop: the
//!   command is ramped to zero at the controller's `limits.stop_deceleration` /
//!   `stop_yaw_deceleration`, and the controller is fed zero force, no feet, and the commanded
//!   twist as odometry. The stop runs until the command is zero; motion resumes only then,
//!   with the inputs fresh again, from a controller reset to rest (the user has to push again).
//! * **Deadlines.** A cycle whose end (sink included) is later than its scheduled start plus
//!   one period is an overrun: counted, and the real time since the previous cycle goes to the
//!   controller (which stops on a step longer than `max_time_step`).
//!   [`CycleConfig::overrun_latch_after`] consecutive overruns latch a stop
//!   ([`RuntimeStop::Overruns`]) until [`RuntimeControl::clear_latched_stop`] and a new arm.
//!
//! # The exchange
//! Inputs and outputs go through the `triple_buffer` crate, the diagnostics through `rtrb`
//! (both allocation-free after construction, wait-free, cache-padded), replacing a hand-written
//! triple buffer and ring without padding and with a shared counter written every cycle.
//! `cargo bench -p rollator-runtime --bench exchange` runs both side by side: the crates cost
//! up to a few tens of nanoseconds more per operation, well under a microsecond per cycle
//! (below 0.1 % of a 1 ms period), which buys maintained, tested code instead of our own
//! `unsafe` (or a `loom` proof of it).
//!
//! # Wake-up latency
//! `latency-vs-cyclictest.sh` (in this crate's directory) runs `cyclictest` and the `jitter`
//! example one after the other at the same priority, interval and CPU and prints both with
//! their ratio. What made the difference on the development VM: `cyclictest` holds
//! `/dev/cpu_dma_latency` at 0 us, which keeps the idle CPU out of its slow-to-leave idle
//! state; without that request the runtime woke about 2.5x later at the median and 5-7x at
//! p99. [`RealtimeConfig::cpu_dma_latency_us`] now makes the same request (default 0 us). The
//! other suspects measured without effect: the driver-side thread publishing every
//! millisecond, the diagnostics drain, page faults (none in the loop: `mlockall` and the
//! pre-faulted stack). Timer slack does not apply to `SCHED_FIFO` threads; it is set to 1 ns
//! anyway for the non-real-time fallback. Since then the runtime and `cyclictest` are level
//! within the machine's own noise, which `--aa` measures by running `cyclictest` against itself:
//! on the shared development VM its p99 ratio alone wanders by 0.7-2.4x from round to round,
//! and the maxima (tens of ms) come with the hypervisor's steal time, printed beside them.
//!
#![warn(missing_docs)]

mod control;
mod cycle;
mod diagnostics;
mod error;
mod exchange;
mod replay;
mod rt;
mod samples;
mod schedule;
mod sink;
mod thread;
#[cfg(feature = "tokio")]
mod virtual_time;

pub use control::{FaultCode, RuntimeControl, RuntimeState, RuntimeStop};
pub use cycle::{
    ControlCycle, CycleConfig, CycleOutcome, CycleSnapshot, DIAGNOSTICS_CAPACITY, DriverSide,
    Snapshots,
};
pub use diagnostics::{
    DiagnosticsLog, DiagnosticsStats, DiagnosticsWindow, LatencyHistogram, LatencySummary,
};
pub use error::RuntimeError;
pub use exchange::{Latest, Publisher, RingConsumer};
pub use replay::{CycleReplay, ReplayMismatch, ReplayedCycle, same_report};
pub use rt::{
    RealtimeConfig, RealtimeRefusal, RealtimeStatus, RealtimeStep, set_current_thread_fifo,
    set_current_thread_other,
};
pub use samples::{
    CycleRecord, CycleReport, FeetSample, HandleSample, OdometrySample, ResetPoint, StaleInputs,
    WheelCommand,
};
pub use sink::CycleSink;
pub use thread::{ControlThread, ThreadConfig, spawn};
#[cfg(feature = "tokio")]
pub use virtual_time::run_on_tokio;
