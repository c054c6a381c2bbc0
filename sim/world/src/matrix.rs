//! The fault matrix: for a full-stack run with a `[[fault]]`, what the robot did about it,
//! measured from the true world ([`crate::Timeline`]), the program's safety states and its
//! flight recording, against the bounds the robot configuration states.
//!
//! Per row ([`FaultRow::measure`]):
//! * **detection**: from the fault's injection to the first safety state other than *armed*
//!   (a fault stop, or the user's stop for hands off); bound: the configuration's detection
//!   bound for that fault ([`detection_bound`]) plus [`DETECTION_MARGIN`];
//! * **reaction**: the safety state reached and the stop kind (controlled: the control thread
//!   ramps at `controller.limits.stop_deceleration`; quick: the drives ramp at their own
//!   0x6085);
//! * **standstill**: from the injection until both wheels' rims are first below
//!   [`STANDSTILL_MPS`] after the detection; bound: the detection bound plus the speed at
//!   detection over the stop's deceleration plus [`STANDSTILL_MARGIN`]; and how far the robot
//!   moved after it, to the end of the run, bound [`MAX_DRIFT_AFTER_STANDSTILL_M`] (a drive
//!   in its fault state has its power stage off: its holding brake keeps the wheel);
//! * **deceleration**: the largest slowing of the robot over any [`DECELERATION_WINDOW`]
//!   from the injection on; bound: the stop's deceleration (for a quick stop
//!   `drives.quick_stop_mps2`, or without one the drives' 0x6085 plus
//!   [`QUICK_STOP_DECELERATION_MARGIN`]);
//! * **band violation**: the largest distance of the user's feet outside
//!   `[d_min, d_max]` from the injection to the end of the run; bound [`MAX_VIOLATION_M`];
//! * **recording**: a recording of the stop (kind fault, or stop for hands off) was written
//!   during the run, nothing lost (every stream's `lost` 0, no cycle missing) and its cycles
//!   cover the injection to the standstill (without one: to the standstill's bound).
//!
//! The program's own faults ([`ProgramFigures`]): for a SIGTERM the detection is the
//! program's stop (its safety state *stopping*), the stop a controlled one, and the recording
//! the shutdown's, and the shutdown must have disabled and NMT-stopped the drives; for a
//! SIGKILL the program is gone, so the detection is the drives' own watchdog (both found the
//! master's heartbeat lost), the stop their quick stop, and nothing may come from the program
//! after it: no frame, no recording, the laser's port closed.
//!
//! A CPU hog beside the program ([`HostFigures`]) needs no stop: a hog at normal priority
//! must leave the robot armed, the band kept and the control thread's missed deadlines in a
//! row under `safety.max_consecutive_overruns`; the row gives the control thread's lateness
//! and missed deadlines during the hog. If the program does stop, the stop is held to the
//! bounds of every other row, with the stop to begin during the hog (or within
//! `safety.control_stale_ms` of its end).

use std::path::Path;
use std::time::{Duration, Instant};

use rollator_robot::async_runtime::AsyncScheduling;
use rollator_robot::recorder::RecordingKind;
use rollator_robot::{Recording, RobotConfig, SafetyState, StopKind};
use rollator_sim::FaultKind;

use crate::report::RunRecord;

/// Added to every detection bound: the safety task's tick (5 ms) and one tick of the driver or
/// emulator that notices the fault (5 ms).
pub const DETECTION_MARGIN: Duration = Duration::from_millis(10);
/// A wheel's rim slower than this is at standstill, m/s (the safety monitor's
/// `safety.standstill_rad_s` default, 0.05 rad/s, on a 0.1 m wheel is 0.005 m/s).
pub const STANDSTILL_MPS: f64 = 0.005;
/// Added to the standstill bound: the wheels' velocity loop lags the ramp by its time
/// constant (about 30 ms), and where it holds zero against the user's push after the ramp the
/// wheel undershoots (to -0.35 rad/s measured) and settles into the standstill band with a
/// time constant of about 70 ms: up to about 230 ms after the ramp's end.
pub const STANDSTILL_MARGIN: Duration = Duration::from_millis(250);
/// The window the deceleration is measured over: long enough that the velocity loop's
/// millisecond ripple does not count as deceleration, short enough for the shortest stop.
pub const DECELERATION_WINDOW: Duration = Duration::from_millis(20);
/// The deceleration bound's margin for a quick stop at the drives' own ramp (0x6085), when
/// the robot states no bound of its own (`drives.quick_stop_mps2`, which the program writes
/// 0x6085 below, and which then is the bound without a margin): the drive's velocity integrator still holds the current that was accelerating the
/// wheel when the quick stop came, and gives it back during the ramp (1.6 % to 1.9 % measured;
/// the emulated drive feeds its ramps' acceleration forward, so a steady wheel follows the ramp
/// within 0.4 %). A controlled stop has no margin: the control thread paces its ramp by the
/// measured deceleration (`rollator_control::pacing`), so the robot never decelerates harder
/// than `controller.limits.stop_deceleration`.
pub const QUICK_STOP_DECELERATION_MARGIN: f64 = 0.025;
/// How far the robot may move after it first stood still, to the end of the run, m: a stop
/// holds (the drives hold zero speed, `safety.after_stop = "hold"`); 20 mm leaves room for the
/// velocity loop's settling against the push (2 to 8 mm measured).
pub const MAX_DRIFT_AFTER_STANDSTILL_M: f64 = 0.020;
/// The largest band violation a stop may cause, m: 20 mm, the width of a shoe's sole edge the
/// user does not feel; the stops keep the band by more than that (see docs/faults.md).
pub const MAX_VIOLATION_M: f64 = 0.020;

/// One row of the matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultRow {
    /// The scenario.
    pub scenario: String,
    /// The fault injected.
    pub fault: String,
    /// The fault the program reported (or the user's stop), in words.
    pub reported: Option<String>,
    /// From injection to the first state other than armed.
    pub detection: Option<Duration>,
    /// The configured detection bound (without the margin).
    pub detection_bound: Duration,
    /// The state reached.
    pub state: Option<SafetyState>,
    /// The stop kind (`None` for the user's stop, which is a controlled one).
    pub stop: Option<StopKind>,
    /// From injection to standstill.
    pub standstill: Option<Duration>,
    /// Its bound.
    pub standstill_bound: Duration,
    /// How far the robot's reference point got from where it first stood still, by the end
    /// of the run, m (a wheel left unpowered rolls under the user's push).
    pub moved_after_standstill_m: f64,
    /// The wheels whose drive was unpowered at the scenario's end (not in *Operation
    /// enabled* or *Quick stop active*: a fault, a reboot, disabled): free to roll.
    pub unpowered: Vec<&'static str>,
    /// The robot's speed at the detection, m/s.
    pub speed_at_detection_mps: f64,
    /// The largest deceleration after the injection, m/s^2.
    pub max_deceleration_mps2: f64,
    /// The stop's deceleration bound without the margin, m/s^2: a controlled stop's
    /// `controller.limits.stop_deceleration`; a quick stop's `drives.quick_stop_mps2`, or
    /// without one the drives' own 0x6085.
    pub deceleration_bound_mps2: f64,
    /// The margin on that bound, a fraction: [`QUICK_STOP_DECELERATION_MARGIN`] for a quick
    /// stop at the drives' own 0x6085 (no bound of the robot's), else 0.
    pub deceleration_margin: f64,
    /// The largest band violation after the injection, m.
    pub peak_violation_m: f64,
    /// The recording of the stop, and what is wrong with it.
    pub recording: Result<String, String>,
    /// After a `program` fault (SIGTERM, SIGKILL): what the program did and left.
    pub program: Option<ProgramFigures>,
    /// A CPU hog: the control thread during it.
    pub host: Option<HostFigures>,
}

/// The control thread's cycles in a span of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleFigures {
    /// Cycles scheduled in the span.
    pub cycles: usize,
    /// Missed deadlines: the cycles that overran (the runtime's count).
    pub missed: usize,
    /// The most missed deadlines in a row (what `safety.max_consecutive_overruns` bounds).
    pub missed_in_a_row: usize,
    /// Periods with no cycle due at all: a thread held off its CPU for longer than a period
    /// skips them to catch up (the runtime's `skipped_periods`).
    pub skipped: usize,
    /// The longest time between two due cycles (or a span's edge and its nearest cycle).
    pub longest_gap: Duration,
    /// Wake-up lateness, median and largest.
    pub lateness_median: Duration,
    /// Largest wake-up lateness.
    pub lateness_max: Duration,
}

impl CycleFigures {
    fn of(record: &RunRecord, from: Instant, to: Instant) -> CycleFigures {
        // By the time a cycle was due, not when it started: a cycle held off past the span's
        // end belongs to it.
        let scheduled = |c: &crate::CycleObservation| c.start - c.lateness;
        let cycles: Vec<&crate::CycleObservation> = record
            .cycles
            .iter()
            .filter(|c| scheduled(c) >= from && scheduled(c) < to)
            .collect();
        let mut lateness: Vec<Duration> = cycles.iter().map(|c| c.lateness).collect();
        lateness.sort();
        let period = record.period.as_secs_f64().max(1e-6);
        let periods =
            |a: Instant, b: Instant| b.saturating_duration_since(a).as_secs_f64() / period;
        // Periods with no cycle due: between two due times, and from the span's start to the
        // first (the span starts at no particular phase of the cycle).
        let (mut run, mut missed_in_a_row, mut skipped) = (0, 0, 0);
        let mut longest_gap = Duration::ZERO;
        let mut previous: Option<Instant> = None;
        for c in &cycles {
            let at = scheduled(c);
            skipped += match previous {
                Some(p) => (periods(p, at).round() as usize).max(1) - 1,
                None => periods(from, at).floor() as usize,
            };
            longest_gap = longest_gap.max(at.saturating_duration_since(previous.unwrap_or(from)));
            previous = Some(at);
            run = if c.overrun { run + 1 } else { 0 };
            missed_in_a_row = missed_in_a_row.max(run);
        }
        // From the last due time to the span's end (none at all: the whole span).
        let last = previous.unwrap_or(from);
        skipped += periods(last, to).floor() as usize;
        longest_gap = longest_gap.max(to.saturating_duration_since(last));
        let missed = cycles.iter().filter(|c| c.overrun).count();
        CycleFigures {
            cycles: cycles.len(),
            missed,
            missed_in_a_row,
            skipped,
            longest_gap,
            lateness_median: lateness
                .get(lateness.len() / 2)
                .copied()
                .unwrap_or_default(),
            lateness_max: lateness.last().copied().unwrap_or_default(),
        }
    }

    fn text(&self) -> String {
        format!(
            "{} cycles, {} missed deadlines ({} in a row at most), {} periods skipped (longest gap {:.1} ms), lateness median {} µs, max {:.2} ms",
            self.cycles,
            self.missed,
            self.missed_in_a_row,
            self.skipped,
            self.longest_gap.as_secs_f64() * 1e3,
            self.lateness_median.as_micros(),
            self.lateness_max.as_secs_f64() * 1e3
        )
    }
}

/// What a CPU hog's row checks beyond the others' columns.
#[derive(Debug, Clone, PartialEq)]
pub struct HostFigures {
    /// The control thread during the hog.
    pub during: CycleFigures,
    /// The control thread over as long a span just before the hog.
    pub before: CycleFigures,
    /// `safety.max_consecutive_overruns`: that many in a row are a fault.
    pub max_consecutive_overruns: u32,
    /// The hog's threads' CPU time.
    pub hog_cpu: Duration,
    /// How long the hog ran.
    pub hog_span: Duration,
    /// The hog's and the program's CPUs, the emulated hardware's (empty: every CPU), the
    /// control thread's CPU and priority.
    pub hog_cpus: Vec<usize>,
    /// The emulated hardware's CPUs.
    pub hardware_cpus: Vec<usize>,
    /// The control thread's CPU and SCHED_FIFO priority.
    pub control_thread: (Option<usize>, i32),
    /// How the program's asynchronous side was scheduled.
    pub program_scheduling: rollator_robot::async_runtime::AsyncScheduling,
    /// A hog thread that could not be pinned or prioritised.
    pub hog_error: Option<String>,
    /// Both drives still in *Operation enabled* at the scenario's end (not stopped by their
    /// own watchdog behind a program that did not notice).
    pub drives_enabled_at_end: bool,
}

impl HostFigures {
    fn of(record: &RunRecord, config: &RobotConfig) -> Option<HostFigures> {
        let host = record.host.as_ref()?;
        let &(start, end) = host.hog_spans.first()?;
        let span = end - start;
        Some(HostFigures {
            during: CycleFigures::of(record, start, end),
            before: CycleFigures::of(record, start.checked_sub(span)?, start),
            max_consecutive_overruns: config.safety.max_consecutive_overruns,
            hog_cpu: host.hog_cpu,
            hog_span: span,
            hog_cpus: host.hog_cpus.clone(),
            hardware_cpus: host.hardware_cpus.clone(),
            control_thread: host.control_thread,
            program_scheduling: host.program_scheduling,
            hog_error: host.hog_error.clone(),
            drives_enabled_at_end: record
                .drive_states
                .iter()
                .all(|s| *s == rollator_drive_emulator::DriveState::OperationEnabled),
        })
    }

    fn problems(&self, stopped: bool) -> Vec<String> {
        let mut problems = Vec::new();
        if !stopped && !self.drives_enabled_at_end {
            problems.push(
                "the program reported no stop, but a drive was not enabled at the end".to_string(),
            );
        }
        if let Some(e) = &self.hog_error {
            problems.push(e.clone());
        }
        // A hog that did not spin tests nothing: its threads must have had CPU time (a
        // quarter of the span: it is shared with the rest of the machine).
        if self.hog_cpu < self.hog_span / 4 {
            problems.push(format!(
                "the hog spun only {:.0} ms of CPU time in {:.0} ms",
                self.hog_cpu.as_secs_f64() * 1e3,
                self.hog_span.as_secs_f64() * 1e3
            ));
        }
        if self.during.missed_in_a_row >= self.max_consecutive_overruns as usize {
            problems.push(format!(
                "{} missed deadlines in a row during the hog, {} are a fault",
                self.during.missed_in_a_row, self.max_consecutive_overruns
            ));
        }
        problems
    }

    fn text(&self) -> String {
        let cpus = |c: &[usize]| {
            if c.is_empty() {
                "any CPU".to_string()
            } else {
                format!(
                    "CPU {}",
                    c.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
                )
            }
        };
        format!(
            "control thread (SCHED_FIFO {}, {}) during the hog: {}; the {:.0} ms before: {}; hog: {:.2} s CPU on {}, program's tasks there too ({}); devices and world on {} at SCHED_FIFO {}",
            self.control_thread.1,
            self.control_thread
                .0
                .map_or("any CPU".to_string(), |c| format!("CPU {c}")),
            self.during.text(),
            self.hog_span.as_secs_f64() * 1e3,
            self.before.text(),
            self.hog_cpu.as_secs_f64(),
            cpus(&self.hog_cpus),
            match self.program_scheduling {
                AsyncScheduling::Fifo(priority) => format!("SCHED_FIFO {priority}"),
                AsyncScheduling::Other => "SCHED_OTHER".to_string(),
                AsyncScheduling::RefusedFifo(priority) =>
                    format!("SCHED_OTHER, SCHED_FIFO {priority} refused"),
            },
            cpus(&self.hardware_cpus),
            crate::host::HARDWARE_PRIORITY
        )
    }
}

/// What a `program` fault's row checks beyond the others' columns.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramFigures {
    /// Killed (SIGKILL), rather than stopped (SIGTERM).
    pub killed: bool,
    /// Per drive (left, right): from the injection to its watchdog finding the master's
    /// heartbeat lost.
    pub drive_watchdog: [Option<Duration>; 2],
    /// Frames the program sent after the injection, and the last one's time from it.
    pub frames_after: (usize, Option<Duration>),
    /// This process's descriptors on the laser's pty before the injection and 1 ms after.
    pub laser_port_fds: (usize, usize),
    /// Recordings written after the injection.
    pub recordings_after: usize,
    /// Command lines the laser received after the injection.
    pub laser_commands_after: u64,
    /// SIGTERM: the shutdown's report.
    pub shutdown: Option<rollator_robot::ShutdownReport>,
}

impl ProgramFigures {
    fn of(end: &crate::ProgramEnd) -> ProgramFigures {
        let since = |t: Instant| t.saturating_duration_since(end.at);
        ProgramFigures {
            killed: end.killed,
            drive_watchdog: end.drive_watchdog.map(|t| t.map(since)),
            frames_after: (end.frames_after.0, end.frames_after.1.map(since)),
            laser_port_fds: end.laser_port_fds,
            recordings_after: end.recordings_after,
            laser_commands_after: end.laser_commands_after,
            shutdown: end.shutdown.clone(),
        }
    }

    /// When both drives' watchdogs had fired (a killed program's "detection").
    fn both_watchdogs(&self) -> Option<Duration> {
        let [left, right] = self.drive_watchdog;
        left.zip(right).map(|(l, r)| l.max(r))
    }

    fn problems(&self) -> Vec<String> {
        let mut problems = Vec::new();
        if self.killed {
            if self.frames_after.0 != 0 {
                problems.push(format!(
                    "the killed program sent {} frames after the kill (the last {:?} after it)",
                    self.frames_after.0, self.frames_after.1
                ));
            }
            if self.laser_port_fds.1 >= self.laser_port_fds.0 {
                problems.push(format!(
                    "the laser's port is still open ({} descriptors before the kill, {} after)",
                    self.laser_port_fds.0, self.laser_port_fds.1
                ));
            }
            if self.laser_commands_after != 0 {
                problems.push(format!(
                    "the laser received {} commands after the kill",
                    self.laser_commands_after
                ));
            }
            if self.recordings_after != 0 {
                problems.push(format!(
                    "{} recordings written after the kill",
                    self.recordings_after
                ));
            }
            for (side, fired) in ["left", "right"].iter().zip(self.drive_watchdog) {
                if fired.is_none() {
                    problems.push(format!(
                        "the {side} drive's watchdog never found the master's heartbeat lost"
                    ));
                }
            }
        } else {
            match &self.shutdown {
                None => problems.push("the shutdown failed or did not finish".to_string()),
                Some(report) => {
                    if !(report.drives_disabled && report.master_stopped && report.nmt_stopped) {
                        problems.push(format!(
                            "shutdown incomplete: drives disabled {}, master stopped {}, NMT stopped {}",
                            report.drives_disabled, report.master_stopped, report.nmt_stopped
                        ));
                    }
                    if report.stop.is_none_or(|s| !s.standstill) {
                        problems.push(format!(
                            "the shutdown's stop did not end at a measured standstill: {:?}",
                            report.stop
                        ));
                    }
                    if report.recording.is_none() {
                        problems.push("the shutdown wrote no recording".to_string());
                    }
                }
            }
        }
        problems
    }
}

/// When the stop can begin at the latest, from the injection: the detection bound, or, for a
/// drive the master cannot reach (off the bus, or a bus flooded by a babbling node), the
/// drive's own watchdog (`drives.<side>.watchdog_timeout_ms` after the last of the master's
/// heartbeats, `drives.master_heartbeat_ms` apart), whichever is later.
pub fn stop_start_bound(kind: &FaultKind, config: &RobotConfig, period: Duration) -> Duration {
    let detection = detection_bound(kind, config, period);
    let watchdog = |d: &rollator_robot::Drive| {
        Duration::from_millis(d.watchdog_timeout_ms + config.drives.master_heartbeat_ms)
    };
    match *kind {
        FaultKind::DriveSilent { side } => detection.max(watchdog(match side {
            rollator_sim::FaultSide::Left => &config.drives.left,
            rollator_sim::FaultSide::Right => &config.drives.right,
        })),
        FaultKind::Babbling {
            bus: rollator_sim::FaultBus::Drives,
            ..
        } => detection
            .max(watchdog(&config.drives.left))
            .max(watchdog(&config.drives.right)),
        // A killed program: the drives' watchdog is the detection.
        _ => detection,
    }
}

/// The configuration's detection bound for `kind` (see the module docs).
pub fn detection_bound(kind: &FaultKind, config: &RobotConfig, period: Duration) -> Duration {
    let ms = Duration::from_millis;
    let s = &config.safety;
    let drive = |side: rollator_sim::FaultSide| match side {
        rollator_sim::FaultSide::Left => &config.drives.left,
        rollator_sim::FaultSide::Right => &config.drives.right,
    };
    // Faults reported by a frame (EMCY, error frames) are seen at the safety task's next tick.
    let at_once = ms(5);
    match *kind {
        FaultKind::DriveEmcy { .. } | FaultKind::BusOff { .. } | FaultKind::ErrorPassive { .. } => {
            at_once
        }
        FaultKind::HeartbeatLost { side } => ms(drive(side).heartbeat_timeout_ms),
        FaultKind::DriveSilent { side } | FaultKind::DriveReboot { side } => {
            ms(drive(side).feedback_timeout_ms)
        }
        FaultKind::Babbling {
            bus: rollator_sim::FaultBus::Drives,
            ..
        } => ms(config
            .drives
            .left
            .feedback_timeout_ms
            .max(config.drives.right.feedback_timeout_ms)),
        FaultKind::Babbling {
            bus: rollator_sim::FaultBus::Sensors,
            ..
        } => ms(s.jr3_stale_ms),
        FaultKind::Jr3Silent { .. } | FaultKind::Jr3Bootup { .. } => ms(s.jr3_stale_ms),
        // The sensor's own low-pass filter (jr3.cutoff_hz) takes a few samples to reach the
        // clipping value.
        FaultKind::Jr3Saturated { .. } => ms(15),
        FaultKind::Jr3CounterGaps { every_ms, .. } => {
            ms(every_ms * u64::from(s.jr3_max_counter_gaps)).min(ms(s.jr3_counter_gap_window_ms))
        }
        FaultKind::LaserUnplugged { .. }
        | FaultKind::LaserGarbage { .. }
        | FaultKind::LaserStalled { .. }
        | FaultKind::LaserChecksums { .. } => ms(s.laser_stale_ms),
        FaultKind::FeetLost => ms(s.feet_stale_ms),
        // The handle force falls through the sensor's filter below hands_off_n, then is held
        // there for hands_off_after_ms.
        FaultKind::HandsOff => ms(s.hands_off_after_ms) + ms(15),
        FaultKind::ControlStall { .. } => ms(s.control_stale_ms),
        // The shutdown's stop request reaches the safety task at its next tick.
        FaultKind::Sigterm => at_once,
        // The drive's heartbeat consumer fires `watchdog_timeout_ms` after the master's last
        // heartbeat, which came before the kill.
        FaultKind::Sigkill => ms(config
            .drives
            .left
            .watchdog_timeout_ms
            .max(config.drives.right.watchdog_timeout_ms)),
        // A stop, if the hog causes one, begins while it spins or when the control thread's
        // reports are found stale after it.
        FaultKind::CpuHog { duration_s, .. } => {
            Duration::from_secs_f64(duration_s) + ms(s.control_stale_ms)
        }
        FaultKind::Overruns { late_us, .. } => {
            // Each late cycle takes its lateness (rounded up to the timer's millisecond) and
            // a period.
            let late = Duration::from_micros(late_us).as_millis() as u64 + 1;
            (ms(late) + period) * s.max_consecutive_overruns
        }
    }
}

fn rim_speeds(record: &RunRecord, state: &crate::TrueState) -> [f64; 2] {
    let r = record
        .scenario
        .controller
        .drive
        .wheel_radius
        .max(f64::MIN_POSITIVE);
    state.wheel_speed_rad_s.map(|w| (w * r).abs())
}

impl FaultRow {
    /// Measures the run's first fault (see the module docs); `config` is the robot's.
    pub fn measure(record: &RunRecord, config: &RobotConfig) -> Option<FaultRow> {
        let injected = record.faults.first()?;
        let at = injected.at;
        let states = record.timeline.states();
        let detection_bound = detection_bound(&injected.spec.kind, config, record.period);
        let mark = record
            .safety
            .iter()
            .find(|m| m.at >= at && m.state != SafetyState::Armed);
        let program = record.program_end.as_ref().map(ProgramFigures::of);
        let host = HostFigures::of(record, config);
        // A hog's row ends with the scenario: the program's own shutdown after it (its
        // controlled stop) is no part of it. Every other row has stopped long before.
        let until = host.as_ref().map(|_| record.ended);
        let killed = program.as_ref().filter(|p| p.killed);
        // Killed, the program has no more states: its drives' watchdog is what reacts.
        let detected_at = match killed {
            Some(p) => p.both_watchdogs().map(|d| at + d),
            None => mark.map(|m| m.at),
        };
        let detection = detected_at.map(|t| t - at);
        let stop = match killed {
            Some(_) => detected_at.map(|_| StopKind::Quick),
            None => mark.and_then(|m| m.stop),
        };
        let speed_at = |t: Instant| {
            record
                .timeline
                .at_or_before(t)
                .map_or(0.0, |s| s.v_mps.abs())
        };
        let speed_at_detection_mps = speed_at(detected_at.unwrap_or(at));
        // The drives' own ramp (0x6085 as they hold it) gives the stop's duration; the bound
        // on the deceleration is the robot's `drives.quick_stop_mps2` when it sets one.
        let stop_ramp_mps2 = match stop {
            Some(StopKind::Quick) => record.quick_stop_mps2[0].min(record.quick_stop_mps2[1]),
            _ => config.controller.limits.stop_deceleration,
        };
        let deceleration_bound_mps2 = match (stop, config.drives.quick_stop_mps2) {
            (Some(StopKind::Quick), Some(bound)) => bound,
            _ => stop_ramp_mps2,
        };
        let quick_stop_margin = match (stop, config.drives.quick_stop_mps2) {
            (Some(StopKind::Quick), None) => QUICK_STOP_DECELERATION_MARGIN,
            _ => 0.0,
        };
        let ramp =
            Duration::from_secs_f64(speed_at_detection_mps / stop_ramp_mps2.max(f64::MIN_POSITIVE));
        let standstill_bound = stop_start_bound(&injected.spec.kind, config, record.period)
            + DETECTION_MARGIN
            + ramp
            + STANDSTILL_MARGIN;

        let after: Vec<&crate::TrueState> = states
            .iter()
            .filter(|s| s.at >= at && until.is_none_or(|end| s.at <= end))
            .collect();
        let still =
            |s: &crate::TrueState| rim_speeds(record, s).iter().all(|&v| v < STANDSTILL_MPS);
        let from = detected_at.unwrap_or(at);
        let standstill_index = after.iter().position(|s| s.at >= from && still(s));
        let standstill = standstill_index.map(|i| after[i].at - at);
        let moved_after_standstill_m = standstill_index.map_or(0.0, |i| {
            let p = after[i].pose;
            after[i..]
                .iter()
                .map(|s| (s.pose.x - p.x).hypot(s.pose.y - p.y))
                .fold(0.0, f64::max)
        });

        let mut max_deceleration_mps2: f64 = 0.0;
        let mut j = 0;
        for s in &after {
            while j < after.len() && after[j].at < s.at + DECELERATION_WINDOW {
                j += 1;
            }
            let Some(later) = after.get(j) else { break };
            let dt = (later.at - s.at).as_secs_f64();
            // Slowing down in whichever direction the robot moves.
            let slowed = s.v_mps.abs() - later.v_mps.abs();
            if dt > 0.0 && s.v_mps * later.v_mps >= 0.0 {
                max_deceleration_mps2 = max_deceleration_mps2.max(slowed / dt);
            }
        }

        let band = config.controller.distance;
        let peak_violation_m = after
            .iter()
            .map(|s| {
                let d = s.distance_m();
                (band.d_min - d).max(d - band.d_max).max(0.0)
            })
            .fold(0.0, f64::max);

        // The stop to cover: to the standstill, or, without one (a wheel left unpowered
        // rolls on), to the standstill's bound.
        let cover_until = match (standstill, mark) {
            (Some(d), _) => Some(at + d),
            (None, Some(_)) => Some(at + standstill_bound),
            (None, None) => None,
        };
        let wanted = match (&program, stop) {
            (Some(p), _) if !p.killed => RecordingKind::Shutdown,
            (_, None) => RecordingKind::Stop,
            (_, Some(_)) => RecordingKind::Fault,
        };
        let recording = match killed {
            _ if host.is_some() && mark.is_none() => Ok("no stop: nothing to record".to_string()),
            Some(p) if p.recordings_after == 0 => Ok("nothing written after the kill".to_string()),
            Some(p) => Err(format!("{} written after the kill", p.recordings_after)),
            None => check_recording(record, at, cover_until, wanted),
        };
        Some(FaultRow {
            scenario: record.scenario.name.clone(),
            fault: injected.spec.kind.label(),
            reported: match (&program, killed) {
                _ if host.is_some() && mark.is_none() => {
                    Some("nothing: armed throughout".to_string())
                }
                (_, Some(p)) => {
                    let ms = |d: Option<Duration>| {
                        d.map_or("never".to_string(), |d| format!("{} ms", d.as_millis()))
                    };
                    Some(format!(
                        "drives' watchdog: master heartbeat lost (left {}, right {}); from the \
                         program after the kill: {} frames, {} laser commands, laser port {}",
                        ms(p.drive_watchdog[0]),
                        ms(p.drive_watchdog[1]),
                        p.frames_after.0,
                        p.laser_commands_after,
                        if p.laser_port_fds.1 < p.laser_port_fds.0 {
                            "closed"
                        } else {
                            "still open"
                        }
                    ))
                }
                (Some(_), None) => mark.map(|m| format!("{} (shutdown)", m.state)),
                (None, _) => mark.map(|m| {
                    m.fault
                        .clone()
                        .unwrap_or_else(|| format!("{} (user's stop)", m.state))
                }),
            },
            detection,
            detection_bound,
            state: if killed.is_some() {
                None
            } else {
                mark.map(|m| m.state)
            },
            stop,
            standstill,
            standstill_bound,
            moved_after_standstill_m,
            unpowered: [("left wheel", 0), ("right wheel", 1)]
                .into_iter()
                .filter(|(_, i)| {
                    !matches!(
                        record.drive_states[*i],
                        rollator_drive_emulator::DriveState::OperationEnabled
                            | rollator_drive_emulator::DriveState::QuickStopActive
                    )
                })
                .map(|(name, _)| name)
                .collect(),
            speed_at_detection_mps,
            max_deceleration_mps2,
            deceleration_bound_mps2,
            deceleration_margin: quick_stop_margin,
            peak_violation_m,
            recording,
            program,
            host,
        })
    }

    /// What breaks a bound, in words; empty when the row holds.
    pub fn problems(&self) -> Vec<String> {
        let mut problems = Vec::new();
        if let Some(host) = &self.host {
            problems.extend(host.problems(self.detection.is_some()));
            if self.detection.is_none() {
                // No stop needed: the robot stayed armed; the band and the deceleration are
                // still held below.
                self.motion_problems(&mut problems);
                return problems;
            }
        }
        match self.detection {
            None => problems.push("never detected: the robot stayed armed".to_string()),
            Some(d) if d > self.detection_bound + DETECTION_MARGIN => problems.push(format!(
                "detected after {:.0} ms, bound {} ms + {} ms",
                d.as_secs_f64() * 1e3,
                self.detection_bound.as_millis(),
                DETECTION_MARGIN.as_millis()
            )),
            Some(_) => {}
        }
        match self.standstill {
            None => problems.push("never came to a standstill".to_string()),
            Some(s) if s > self.standstill_bound => problems.push(format!(
                "standstill after {:.0} ms, bound {:.0} ms",
                s.as_secs_f64() * 1e3,
                self.standstill_bound.as_secs_f64() * 1e3
            )),
            Some(_) => {}
        }
        if self.moved_after_standstill_m > MAX_DRIFT_AFTER_STANDSTILL_M {
            problems.push(format!(
                "moved {:.0} mm after standing still, bound {:.0} mm{}",
                self.moved_after_standstill_m * 1e3,
                MAX_DRIFT_AFTER_STANDSTILL_M * 1e3,
                if self.unpowered.is_empty() {
                    String::new()
                } else {
                    format!(" ({} unpowered)", self.unpowered.join(", "))
                }
            ));
        }
        self.motion_problems(&mut problems);
        if let Err(e) = &self.recording {
            problems.push(format!("recording: {e}"));
        }
        if let Some(program) = &self.program {
            problems.extend(program.problems());
        }
        problems
    }

    /// The deceleration and the band, for every row.
    fn motion_problems(&self, problems: &mut Vec<String>) {
        if self.max_deceleration_mps2
            > self.deceleration_bound_mps2 * (1.0 + self.deceleration_margin())
        {
            problems.push(format!(
                "decelerated at {:.2} m/s^2, bound {:.2} m/s^2 + {:.1} %",
                self.max_deceleration_mps2,
                self.deceleration_bound_mps2,
                self.deceleration_margin() * 100.0
            ));
        }
        if self.peak_violation_m > MAX_VIOLATION_M {
            problems.push(format!(
                "band violated by {:.1} mm, bound {:.0} mm",
                self.peak_violation_m * 1e3,
                MAX_VIOLATION_M * 1e3
            ));
        }
    }

    /// The deceleration bound's margin for this row's stop, a fraction of its deceleration.
    pub fn deceleration_margin(&self) -> f64 {
        self.deceleration_margin
    }

    /// The row in Markdown (the columns of [`MATRIX_HEADER`]).
    pub fn markdown(&self) -> String {
        let ms = |d: Option<Duration>| {
            d.map_or("never".to_string(), |d| {
                format!("{:.0} ms", d.as_secs_f64() * 1e3)
            })
        };
        let reaction = match (&self.program, self.state, self.stop) {
            (Some(p), _, Some(_)) if p.killed => {
                "program gone; drives' watchdog, quick stop".to_string()
            }
            (Some(_), Some(state), None) => {
                format!("{state}, controlled stop (shutdown), drives disabled and NMT-stopped")
            }
            (_, Some(state), Some(stop)) => format!("{state}, {stop:?} stop").to_lowercase(),
            (_, Some(state), None) => format!("{state}, controlled stop (user's)"),
            (_, None, _) => "none".to_string(),
        };
        let no_stop = self.host.is_some() && self.detection.is_none();
        let reported = match &self.host {
            Some(host) => format!(
                "{}; {}",
                self.reported.as_deref().unwrap_or("-"),
                host.text()
            ),
            None => self.reported.as_deref().unwrap_or("-").to_string(),
        };
        let verdict = if self.problems().is_empty() {
            "holds".to_string()
        } else {
            format!("**fails**: {}", self.problems().join("; "))
        };
        format!(
            "| {} | {} | {} (≤ {} + {}) | {} | {} (≤ {:.0} ms) | {}{} | {:.2} (≤ {:.2}{}) | {:.1} | {} | {} |",
            self.fault,
            reported,
            if no_stop {
                "no stop needed".to_string()
            } else {
                ms(self.detection)
            },
            self.detection_bound.as_millis(),
            DETECTION_MARGIN.as_millis(),
            if no_stop {
                "none needed: armed throughout".to_string()
            } else {
                reaction
            },
            if no_stop {
                "none needed".to_string()
            } else {
                ms(self.standstill)
            },
            self.standstill_bound.as_secs_f64() * 1e3,
            if no_stop {
                "-".to_string()
            } else {
                format!("{:.0}", self.moved_after_standstill_m * 1e3)
            },
            if self.unpowered.is_empty() {
                String::new()
            } else {
                format!(" ({} unpowered)", self.unpowered.join(", "))
            },
            self.max_deceleration_mps2,
            self.deceleration_bound_mps2,
            match self.deceleration_margin() {
                0.0 => String::new(),
                margin => format!(" + {:.1} %", margin * 100.0),
            },
            self.peak_violation_m * 1e3,
            match &self.recording {
                Ok(r) if self.program.as_ref().is_some_and(|p| p.killed) => {
                    format!("none: a killed process writes nothing ({r})")
                }
                Ok(r) => format!("complete ({r})"),
                Err(e) => format!("**incomplete**: {e}"),
            },
            verdict
        )
    }
}

/// The matrix's header rows.
pub const MATRIX_HEADER: &str = "| fault injected | reported | detection (bound + margin, ms) | reaction | standstill (bound) | moved after standstill, mm (≤ 20) | largest deceleration, m/s² (bound + margin) | peak band violation, mm | flight recording | bounds |\n|---|---|---|---|---|---|---|---|---|---|";

/// The whole matrix in Markdown.
pub fn markdown(rows: &[FaultRow]) -> String {
    let mut text = String::from(MATRIX_HEADER);
    for row in rows {
        text.push('\n');
        text.push_str(&row.markdown());
    }
    text.push('\n');
    text
}

fn check_recording(
    record: &RunRecord,
    injected: Instant,
    until: Option<Instant>,
    wanted: RecordingKind,
) -> Result<String, String> {
    let cycle_at = |t: Instant| record.cycles.iter().find(|c| c.start >= t).map(|c| c.cycle);
    let first = cycle_at(injected).ok_or("no control cycle after the injection")?;
    let last = match until {
        Some(t) => cycle_at(t).unwrap_or(first),
        None => return Err("no stop to cover".to_string()),
    };
    let mut seen = Vec::new();
    for path in &record.recordings {
        let recording = Recording::load(Path::new(path)).map_err(|e| e.to_string())?;
        let m = &recording.manifest;
        seen.push(format!("{:?}", m.kind).to_lowercase());
        if m.kind != wanted {
            continue;
        }
        if m.lost != 0 || m.streams.cycle_gaps != 0 {
            return Err(format!(
                "{}: {} entries lost, {} cycles missing",
                path.display(),
                m.lost,
                m.streams.cycle_gaps
            ));
        }
        let (Some(a), Some(b)) = (recording.cycles.first(), recording.cycles.last()) else {
            return Err(format!("{}: no cycles", path.display()));
        };
        if a.cycle <= first && b.cycle >= last {
            return Ok(format!("cycles {}..={}, nothing lost", a.cycle, b.cycle));
        }
        return Err(format!(
            "{}: cycles {}..={} do not cover {first}..={last}",
            path.display(),
            a.cycle,
            b.cycle
        ));
    }
    Err(format!(
        "no {wanted:?} recording (written: {})",
        if seen.is_empty() {
            "none".to_string()
        } else {
            seen.join(", ")
        }
    ))
}

/// Why a fault scenario could not be run.
#[derive(Debug, thiserror::Error)]
pub enum MatrixError {
    /// The directory could not be listed.
    #[error("cannot list fault scenarios in {}: {source}", path.display())]
    List {
        /// The directory.
        path: std::path::PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// A scenario file is refused.
    #[error(transparent)]
    Scenario(#[from] rollator_sim::ScenarioError),
    /// A scenario has no `[[fault]]`.
    #[error("{}: no [[fault]] entry: nothing to put in the matrix", path.display())]
    NoFault {
        /// The file.
        path: std::path::PathBuf,
    },
    /// The robot configuration is refused.
    #[error(transparent)]
    Setup(#[from] crate::SetupError),
    /// The run failed.
    #[error("{}: {source}", path.display())]
    Run {
        /// The file.
        path: std::path::PathBuf,
        /// The run's error.
        #[source]
        source: Box<crate::run::RunError>,
    },
    /// A directory for the run could not be made.
    #[error("cannot create {}: {source}", path.display())]
    Create {
        /// The directory.
        path: std::path::PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

/// The fault scenarios of `dir`: its `*.toml` files, by name.
pub fn scenario_files(dir: &Path) -> Result<Vec<std::path::PathBuf>, MatrixError> {
    let list = |source| MatrixError::List {
        path: dir.to_owned(),
        source,
    };
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(list)? {
        let path = entry.map_err(list)?.path();
        if path.extension().is_some_and(|e| e == "toml") {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// Seconds the flight recorder keeps, in the matrix's runs (covers a whole run).
pub const MATRIX_RECORDER_SECONDS: u64 = 8;

/// Runs one fault scenario on the full stack on the in-process bus in virtual time (policy
/// smooth, the barrier supervisor of the reference robot), its recordings under `work`, and
/// measures its row.
pub fn run_scenario(path: &Path, work: &Path) -> Result<(FaultRow, RunRecord), MatrixError> {
    let scenario = rollator_sim::Scenario::load(path)?;
    if scenario.fault.is_empty() {
        return Err(MatrixError::NoFault {
            path: path.to_owned(),
        });
    }
    let mut base = crate::BaseConfig::for_scenario(&scenario, path)?;
    let dir = work.join(&scenario.name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|source| MatrixError::Create {
        path: dir.clone(),
        source,
    })?;
    base.config.recorder.enabled = true;
    base.config.recorder.directory = dir.join("recordings");
    base.config.recorder.seconds = MATRIX_RECORDER_SECONDS;
    base.config.recorder.keep = 0;
    let options = crate::run::RunOptions {
        bus: crate::BusChoice::Virtual,
        runtime_dir: dir.clone(),
        devices: crate::DeviceOptions::default(),
        progress: None,
        recordings_dir: None, // the base configuration's, set above
    };
    let policy = rollator_sim::PolicyChoice::Smooth;
    let record =
        crate::run::run_blocking(&scenario, &base, policy, &options).map_err(|source| {
            MatrixError::Run {
                path: path.to_owned(),
                source: Box::new(source),
            }
        })?;
    let config = crate::setup::robot_config(
        &base,
        &scenario,
        policy,
        &crate::BusChoice::Virtual,
        &dir.join("laser"),
    )?;
    let row = FaultRow::measure(&record, &config).ok_or_else(|| MatrixError::NoFault {
        path: path.to_owned(),
    })?;
    Ok((row, record))
}
