//! One control cycle, without threads or clocks of its own: take the application's requests,
//! read the latest inputs and check their age, run [`Controller::step`], publish the command,
//! hand it to the [`CycleSink`], push a diagnostics record.
//!
//! [`ControlCycle::run`] is what the loops call once per period; tests call it directly with a
//! `rollator_time::ManualClock`. It allocates nothing, takes no lock and never blocks.

use std::time::{Duration, Instant};

use rollator_control::{
    Controller, FeetMeasurement, Odometry, StepInput, StepReport, Twist, WheelSpeeds,
};
use rollator_time::Clock;

use crate::control::{RuntimeControl, RuntimeState, RuntimeStop};
use crate::error::RuntimeError;
use crate::exchange::{Latest, Publisher, RingConsumer, RingProducer, latest, ring};
use crate::samples::{
    CycleRecord, CycleReport, FeetSample, HandleSample, OdometrySample, ResetPoint, StaleInputs,
    WheelCommand,
};
use crate::sink::CycleSink;

/// Capacity of the diagnostics ring: about one second of records at 1 kHz.
pub const DIAGNOSTICS_CAPACITY: usize = 1024;

/// Age limits and the deadline policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleConfig {
    /// Handle samples older than this stop the robot (default 10 ms: JR3 data come at 1 kHz).
    pub handle_timeout: Duration,
    /// Feet samples older than this stop the robot; `None` if no feet input is required (the
    /// nominal policy, or a tracker that is not fitted). Default 100 ms (laser at ~10-40 Hz plus
    /// the tracker's latency).
    pub feet_timeout: Option<Duration>,
    /// Odometry samples older than this stop the robot (default 10 ms).
    pub odometry_timeout: Duration,
    /// This many consecutive overruns latch a stop (default 3; at least 1).
    pub overrun_latch_after: u32,
}

impl Default for CycleConfig {
    fn default() -> Self {
        Self {
            handle_timeout: Duration::from_millis(10),
            feet_timeout: Some(Duration::from_millis(100)),
            odometry_timeout: Duration::from_millis(10),
            overrun_latch_after: 3,
        }
    }
}

/// The non-real-time ends of the exchange: what the drivers and the application hold.
#[derive(Debug)]
pub struct DriverSide {
    /// Publish handle forces here (JR3 driver).
    pub handle: Publisher<HandleSample>,
    /// Publish feet measurements here (feet tracker).
    pub feet: Publisher<FeetSample>,
    /// Publish wheel odometry here (drive bus feedback).
    pub odometry: Publisher<OdometrySample>,
    /// Latest wheel command (monitoring; the drives get it from the [`CycleSink`]).
    pub commands: Latest<WheelCommand>,
    /// Latest cycle report (monitoring, the safety monitor, a UI).
    pub reports: Latest<CycleReport>,
    /// Diagnostics records to drain and log ([`crate::DiagnosticsLog`]).
    pub diagnostics: RingConsumer<CycleRecord>,
    /// Arm, disarm, fault stop, clear, shut down.
    pub control: RuntimeControl,
}

/// The control cycle: controller, real-time ends of the exchange, safety state.
#[derive(Debug)]
pub struct ControlCycle {
    controller: Controller,
    config: CycleConfig,
    period: Duration,
    handle: Latest<HandleSample>,
    feet: Latest<FeetSample>,
    odometry: Latest<OdometrySample>,
    commands: Publisher<WheelCommand>,
    reports: Publisher<CycleReport>,
    diagnostics: RingProducer<CycleRecord>,
    control: RuntimeControl,
    state: RuntimeState,
    cycle: u64,
    previous_start: Option<Instant>,
    last_command: Twist,
    overruns: u64,
    consecutive_overruns: u32,
    skipped_periods: u64,
    snapshots: Option<SnapshotSlot>,
}

/// The control thread's end of the snapshot slot: every `every` cycles a copy of the state.
struct SnapshotSlot {
    every: u64,
    input: triple_buffer::Input<Option<CycleSnapshot>>,
}

impl std::fmt::Debug for SnapshotSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SnapshotSlot")
            .field("every", &self.every)
            .finish_non_exhaustive()
    }
}

/// The state a replay of the cycles after `cycle` starts from: the controller as it was after
/// that cycle (a [`Clone`], no heap: it lives on the control thread's stack), the command it
/// sent and its start time (the stop ramp and the next period start from them). Published by
/// [`ControlCycle::snapshots`]; replayed by [`crate::CycleReplay`].
#[derive(Debug, Clone)]
pub struct CycleSnapshot {
    /// The cycle after which it was taken (the next one is `cycle + 1`).
    pub cycle: u64,
    /// The controller after that cycle (after any reset the cycle made).
    pub controller: Controller,
    /// The body twist sent in that cycle.
    pub last_command: Twist,
    /// That cycle's start.
    pub previous_start: Option<Instant>,
    /// The runtime state after that cycle.
    pub state: RuntimeState,
}

/// Reading end of [`ControlCycle::snapshots`]: the newest snapshot, never waiting.
pub struct Snapshots {
    output: triple_buffer::Output<Option<CycleSnapshot>>,
}

impl std::fmt::Debug for Snapshots {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Snapshots").finish_non_exhaustive()
    }
}

impl Snapshots {
    /// A copy of the newest snapshot if one was published since the last call (the older ones
    /// in between are gone: read at least as often as they are taken to keep them all).
    pub fn take_new(&mut self) -> Option<CycleSnapshot> {
        if !self.output.updated() {
            return None;
        }
        self.output.read().clone()
    }
}

/// What one cycle did, for the caller (a loop or a test).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutcome {
    /// The record also pushed into the diagnostics ring.
    pub record: CycleRecord,
    /// The ring was full and the record was dropped.
    pub record_dropped: bool,
    /// The clock reading at the end of the cycle (after the sink).
    pub end: Instant,
}

impl ControlCycle {
    /// A cycle around `controller`, and the driver-side ends of its exchange. The control period
    /// is the controller's `control_period`. The only allocations of the cycle's life happen
    /// here.
    pub fn new(
        controller: Controller,
        config: CycleConfig,
    ) -> Result<(Self, DriverSide), RuntimeError> {
        if config.overrun_latch_after == 0 {
            return Err(RuntimeError::Config {
                key: "overrun_latch_after",
                reason: "must be at least 1".into(),
            });
        }
        for (key, value) in [
            ("handle_timeout", Some(config.handle_timeout)),
            ("feet_timeout", config.feet_timeout),
            ("odometry_timeout", Some(config.odometry_timeout)),
        ] {
            if value == Some(Duration::ZERO) {
                return Err(RuntimeError::Config {
                    key,
                    reason: "must be > 0".into(),
                });
            }
        }
        let period =
            Duration::from_nanos((controller.config().control_period * 1e9).round() as u64);
        let (handle_tx, handle_rx) = latest();
        let (feet_tx, feet_rx) = latest();
        let (odometry_tx, odometry_rx) = latest();
        let (commands_tx, commands_rx) = latest();
        let (reports_tx, reports_rx) = latest();
        let (diagnostics_tx, diagnostics_rx) = ring(DIAGNOSTICS_CAPACITY);
        let control = RuntimeControl::default();
        let cycle = Self {
            controller,
            config,
            period,
            handle: handle_rx,
            feet: feet_rx,
            odometry: odometry_rx,
            commands: commands_tx,
            reports: reports_tx,
            diagnostics: diagnostics_tx,
            control: control.clone(),
            state: RuntimeState::Disarmed,
            cycle: 0,
            previous_start: None,
            last_command: Twist::default(),
            overruns: 0,
            consecutive_overruns: 0,
            skipped_periods: 0,
            snapshots: None,
        };
        let driver = DriverSide {
            handle: handle_tx,
            feet: feet_tx,
            odometry: odometry_tx,
            commands: commands_rx,
            reports: reports_rx,
            diagnostics: diagnostics_rx,
            control,
        };
        Ok((cycle, driver))
    }

    /// From now on, every `every` cycles, a copy of the controller's state for a replay of
    /// the cycles that follow (the flight recorder keeps them): a clone into a preallocated
    /// triple-buffer slot on the control thread, no heap, no lock, no wait. Call before the
    /// loop starts; a second call replaces the first reader.
    pub fn snapshots(&mut self, every: std::num::NonZeroU32) -> Snapshots {
        let (input, output) = triple_buffer::triple_buffer(&None);
        self.snapshots = Some(SnapshotSlot {
            every: u64::from(every.get()),
            input,
        });
        Snapshots { output }
    }

    /// The control period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The runtime state after the last cycle.
    pub fn state(&self) -> RuntimeState {
        self.state
    }

    /// Cycles run so far.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// Overruns so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Periods the loop skipped to catch up after overruns.
    pub fn skipped_periods(&self) -> u64 {
        self.skipped_periods
    }

    pub(crate) fn add_skipped_periods(&mut self, periods: u64) {
        self.skipped_periods += periods;
    }

    /// The controller (e.g. to read its configuration).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The cycle's requests (the same as [`DriverSide::control`]).
    pub fn control(&self) -> &RuntimeControl {
        &self.control
    }

    /// Runs one cycle that was scheduled to start at `scheduled`, then `sink` with its command.
    /// Reads `clock` twice: at the start (lateness) and after the sink (execution time, overrun).
    pub fn run<S: CycleSink + ?Sized>(
        &mut self,
        scheduled: Instant,
        clock: &impl Clock,
        sink: &mut S,
    ) -> CycleOutcome {
        let start = clock.now();
        self.cycle += 1;
        let dt = match self.previous_start {
            Some(previous) => start.saturating_duration_since(previous).as_secs_f64(),
            None => self.controller.config().control_period,
        };
        self.previous_start = Some(start);

        let armed = self.apply_requests();

        let handle = self.handle.read();
        let feet = self.feet.read();
        let odometry = self.odometry.read();
        let too_old = |stamp: Option<Instant>, limit: Duration| match stamp {
            None => true,
            Some(stamp) => start.saturating_duration_since(stamp) > limit,
        };
        let stale = StaleInputs {
            handle: too_old(handle.map(|s| s.stamp), self.config.handle_timeout),
            feet: self
                .config
                .feet_timeout
                .is_some_and(|limit| too_old(feet.map(|s| s.stamp), limit)),
            odometry: too_old(odometry.map(|s| s.stamp), self.config.odometry_timeout),
        };

        if self.consecutive_overruns >= self.config.overrun_latch_after
            && !matches!(self.state, RuntimeState::Latched(_))
        {
            self.state = RuntimeState::Latched(RuntimeStop::Overruns);
        }
        if stale.any() && self.state == RuntimeState::Running {
            self.state = RuntimeState::Stopping(RuntimeStop::StaleInput);
        }

        let following = self.state == RuntimeState::Running;
        let (force, moment) = match handle {
            Some(handle) if following => (handle.force, handle.moment),
            _ => (0.0, 0.0),
        };
        let feet = if stale.feet {
            None
        } else {
            feet.map(|s| s.measurement)
        };
        let odometry_stamp = odometry.map(|s| s.stamp);
        let odometry = match odometry {
            Some(sample) if !stale.odometry => sample.odometry,
            _ => Odometry::Body(self.last_command),
        };
        let input = step_input(force, moment, feet, odometry, start);
        let report = self.controller.step(&input);

        let (twist, wheels) = command_after_step(
            &self.controller,
            &report,
            following,
            self.last_command,
            dt,
            !stale.odometry,
        );
        self.last_command = twist;
        let at_rest = twist == Twist::default();
        let mut controller_reset = armed.then_some(ResetPoint::BeforeStep);
        if at_rest {
            match self.state {
                RuntimeState::Stopping(RuntimeStop::StaleInput) if !stale.any() => {
                    self.controller.reset();
                    controller_reset = Some(ResetPoint::AfterStep);
                    self.state = RuntimeState::Running;
                }
                RuntimeState::Stopping(RuntimeStop::Disarmed) => {
                    self.state = RuntimeState::Disarmed;
                }
                _ => {}
            }
        }

        // The drives stay enabled while a ramp is still running, also in a latched stop.
        let motion_enabled = match self.state {
            RuntimeState::Running | RuntimeState::Stopping(_) => true,
            RuntimeState::Latched(_) => !at_rest,
            RuntimeState::Disarmed => false,
        };
        let lateness = start.saturating_duration_since(scheduled);
        let command = WheelCommand {
            wheels,
            cycle: self.cycle,
            stamp: start,
            lateness,
            motion_enabled,
        };
        self.commands.publish(command);
        self.reports.publish(CycleReport {
            cycle: self.cycle,
            start,
            lateness,
            state: self.state,
            stale,
            overruns: self.overruns,
            consecutive_overruns: self.consecutive_overruns,
            command: wheels,
            controller: report,
        });
        sink.after_cycle(&command, start);

        let end = clock.now();
        let overrun = end > scheduled + self.period;
        if overrun {
            self.overruns += 1;
            self.consecutive_overruns = self.consecutive_overruns.saturating_add(1);
        } else {
            self.consecutive_overruns = 0;
        }
        let record = CycleRecord {
            cycle: self.cycle,
            scheduled,
            lateness,
            execution: end.saturating_duration_since(start),
            overrun,
            state: self.state,
            stale,
            controller_stop: report.stop,
            command: wheels,
            handle_stamp: handle.map(|s| s.stamp),
            odometry_stamp,
            input,
            report,
            followed: following,
            controller_reset,
        };
        let record_dropped = self.diagnostics.push(record).is_err();
        if let Some(slot) = &mut self.snapshots
            && self.cycle.is_multiple_of(slot.every)
        {
            // In place: the slot's controller is overwritten, nothing is allocated or freed.
            let snapshot = slot.input.input_buffer_mut();
            match snapshot {
                Some(s) => {
                    s.cycle = self.cycle;
                    s.controller.clone_from(&self.controller);
                    s.last_command = self.last_command;
                    s.previous_start = self.previous_start;
                    s.state = self.state;
                }
                None => {
                    *snapshot = Some(CycleSnapshot {
                        cycle: self.cycle,
                        controller: self.controller.clone(),
                        last_command: self.last_command,
                        previous_start: self.previous_start,
                        state: self.state,
                    })
                }
            }
            slot.input.publish();
        }
        CycleOutcome {
            record,
            record_dropped,
            end,
        }
    }

    /// Applies the requests taken this period by precedence (see [`RuntimeControl`]): a stop is
    /// never overwritten by an arm or a clear that came after it. True if it armed (and reset
    /// the controller).
    fn apply_requests(&mut self) -> bool {
        let requests = self.control.take();
        if let Some(code) = requests.fault {
            // A latched stop keeps its first reason.
            if !matches!(self.state, RuntimeState::Latched(_)) {
                self.state = RuntimeState::Latched(RuntimeStop::Fault(code));
            }
            return false;
        }
        if requests.disarm {
            match self.state {
                RuntimeState::Running | RuntimeState::Stopping(_) => {
                    self.state = RuntimeState::Stopping(RuntimeStop::Disarmed);
                }
                // Clearing a latch also ends disarmed: the two agree.
                RuntimeState::Latched(_) if requests.clear => self.clear_latch(),
                RuntimeState::Latched(_) | RuntimeState::Disarmed => {}
            }
            return false;
        }
        if requests.clear {
            if matches!(self.state, RuntimeState::Latched(_)) {
                self.clear_latch();
            }
            return false;
        }
        if requests.arm && self.state == RuntimeState::Disarmed {
            // Start from rest: the admittance must not carry a velocity the robot never had.
            self.controller.reset();
            self.state = RuntimeState::Running;
            return true;
        }
        false
    }

    fn clear_latch(&mut self) {
        self.consecutive_overruns = 0;
        // Still moving: finish the ramp as a disarm, then stay disarmed.
        self.state = if self.last_command == Twist::default() {
            RuntimeState::Disarmed
        } else {
            RuntimeState::Stopping(RuntimeStop::Disarmed)
        };
    }
}

/// The controller's input for one cycle: the one place that builds a [`StepInput`]. `now` is
/// the cycle's start; the controller takes the period from successive starts.
fn step_input(
    force: f64,
    moment: f64,
    feet: Option<FeetMeasurement>,
    odometry: Odometry,
    now: Instant,
) -> StepInput {
    StepInput {
        now,
        force,
        moment,
        feet,
        odometry,
    }
}

/// The twist and wheel speeds a cycle sends after the controller's step: the controller's own
/// command while following, otherwise the controller's stop ramp from `last_command` over this
/// cycle's period `dt` (bounded by `max_time_step`), paced by the measured deceleration unless
/// this cycle's odometry was stale. The one place that decides it, for the cycle and for
/// [`crate::CycleReplay`].
pub(crate) fn command_after_step(
    controller: &Controller,
    report: &StepReport,
    following: bool,
    last_command: Twist,
    dt: f64,
    odometry_measured: bool,
) -> (Twist, WheelSpeeds) {
    if following {
        return (report.applied, report.wheels);
    }
    let ramp_dt = dt.min(controller.config().max_time_step);
    let twist = controller.stop_ramp(last_command, ramp_dt, odometry_measured);
    (twist, controller.drive().wheel_speeds(twist))
}
