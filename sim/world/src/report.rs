//! What one full-stack run leaves behind ([`RunRecord`]) and what is made of it: the same
//! [`Trace`] as the model-level simulator's (so the same summary table, CSV, JSON and Fig. 4
//! figure), and the full-stack figures ([`FullStackReport`], [`RunRecord::figure`]): the
//! control thread's wake-up latency and execution time, the measured load of each bus, the
//! end-to-end latency from a JR3 frame's arrival to the drives' RPDO, the frames missing from
//! each cyclic stream, and the safety monitor's states and faults.

use std::time::{Duration, Instant};

use rollator_control::{ConstraintMode, StepInput, StepReport};
use rollator_robot::SafetyState;
use rollator_sim::panels::{Figure, Panel, Series, SeriesStyle};
use rollator_sim::{PolicyChoice, Record, Scenario, Trace};
use serde::Serialize;

use crate::tap::{TappedFrame, answers, load_series};
use crate::world::Timeline;

/// One control cycle as the robot program reported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleObservation {
    /// Cycle number, from 1.
    pub cycle: u64,
    /// When it started (its scheduled time plus its lateness).
    pub start: Instant,
    /// Wake-up latency.
    pub lateness: Duration,
    /// Execution time, the sink (SYNC, RPDOs) included.
    pub execution: Duration,
    /// It ended after the next cycle's scheduled start.
    pub overrun: bool,
    /// Reception time of the handle sample it read.
    pub handle_stamp: Option<Instant>,
    /// The controller's input.
    pub input: StepInput,
    /// The controller's report.
    pub report: StepReport,
    /// The runtime was ramping to zero or latched (a stop), or the controller stopping.
    pub stopping: bool,
}

/// A safety state the monitor entered (from the program's status).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SafetyMark {
    /// When it was seen.
    #[serde(skip)]
    pub at: Instant,
    /// Seconds since the scenario started (negative before it).
    pub t_s: f64,
    /// The state.
    pub state: SafetyState,
    /// The latched fault, in words.
    pub fault: Option<String>,
    /// How the robot was stopped for the latched fault.
    pub stop: Option<rollator_robot::StopKind>,
}

/// The frames one bus carried.
#[derive(Debug, Clone)]
pub struct BusRecord {
    /// `drive bus` or `sensor bus`.
    pub name: String,
    /// Its bitrate.
    pub bitrate: u32,
    /// Every frame, in order.
    pub frames: Vec<TappedFrame>,
    /// Receive errors of the listener.
    pub tap_errors: u64,
}

/// The ids of the cyclic streams (from the configuration's node ids).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamIds {
    /// The drives' node ids (left, right).
    pub drives: [u8; 2],
    /// The JR3 sensors' node ids (left, right).
    pub jr3: [u8; 2],
}

impl StreamIds {
    /// SYNC, on both buses.
    pub const SYNC: u32 = 0x080;

    /// A drive's RPDO1 (controlword, target velocity).
    pub fn rpdo(&self, i: usize) -> u32 {
        0x200 + u32::from(self.drives[i])
    }

    /// A drive's TPDO1 (statusword, velocity).
    pub fn tpdo(&self, i: usize) -> u32 {
        0x180 + u32::from(self.drives[i])
    }

    /// A JR3 sensor's FORCES frame.
    pub fn forces(&self, i: usize) -> u32 {
        0x600 + u32::from(self.jr3[i])
    }
}

/// Everything one full-stack run of one policy leaves behind.
#[derive(Debug, Clone)]
pub struct RunRecord {
    /// The scenario.
    pub scenario: Scenario,
    /// The policy.
    pub policy: PolicyChoice,
    /// The control period.
    pub period: Duration,
    /// When the world started.
    pub started: Instant,
    /// When the robot was armed (the scenario's time zero); `None`: never.
    pub armed_at: Option<Instant>,
    /// When the run ended.
    pub ended: Instant,
    /// Every control cycle the program reported.
    pub cycles: Vec<CycleObservation>,
    /// Cycle records the run lost (a lagging subscriber), 0 normally.
    pub cycles_lost: u64,
    /// The world's true state at every step.
    pub timeline: Timeline,
    /// The safety monitor's states.
    pub safety: Vec<SafetyMark>,
    /// The drive bus, then the sensor bus (one entry when both are one bus).
    pub buses: Vec<BusRecord>,
    /// The cyclic streams' ids.
    pub ids: StreamIds,
    /// JR3 sample pairs the program lost (its counter gaps), left and right.
    pub jr3_counter_gaps: [u64; 2],
    /// Scans the laser emulator could not write (nobody read them).
    pub laser_scans_dropped: u64,
    /// Scans the laser emulator wrote.
    pub laser_scans_sent: u64,
    /// Real time the run took.
    pub wall: Duration,
    /// CPU time the process spent on it.
    pub cpu: Duration,
    /// The scenario's `[[fault]]` entries as they were carried out.
    pub faults: Vec<crate::InjectedFault>,
    /// After a `program` fault (SIGTERM, SIGKILL): what became of the program.
    pub program_end: Option<crate::ProgramEnd>,
    /// A run with a CPU hog (in real time, on two runtimes): where things ran and when the
    /// hog did.
    pub host: Option<HostRecord>,
    /// The flight recorder's recordings of the run (its directories), oldest first.
    pub recordings: Vec<std::path::PathBuf>,
    /// Each drive's quick-stop deceleration (0x6085, also the ramp of its fault reaction) as
    /// the robot feels it, m/s^2 (left, right).
    pub quick_stop_mps2: [f64; 2],
    /// Each drive's CiA 402 state at the scenario's end, before the program's shutdown (left,
    /// right).
    pub drive_states: [rollator_drive_emulator::DriveState; 2],
}

/// Median, 99th percentile and maximum of a set of values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Spread {
    /// How many values.
    pub count: usize,
    /// Their median.
    pub median: f64,
    /// Their 99th percentile.
    pub p99: f64,
    /// Their maximum.
    pub max: f64,
}

impl Spread {
    /// Of `values` (any order).
    pub fn of(mut values: Vec<f64>) -> Spread {
        values.retain(|v| v.is_finite());
        if values.is_empty() {
            return Spread::default();
        }
        values.sort_by(f64::total_cmp);
        let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
        Spread {
            count: values.len(),
            median: at(0.5),
            p99: at(0.99),
            max: *values.last().expect("not empty"),
        }
    }
}

/// One bus in the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusReport {
    /// Its name.
    pub bus: String,
    /// Frames carried during the scenario.
    pub frames: usize,
    /// Mean load during the scenario, percent.
    pub mean_load_percent: f64,
    /// Highest load of a 100 ms window, percent.
    pub max_load_percent: f64,
}

/// A cyclic stream and its missing frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StreamReport {
    /// What it is (`left drive RPDO1 per SYNC`).
    pub stream: String,
    /// Periods (SYNCs) during the scenario.
    pub periods: u64,
    /// Periods without the stream's frame.
    pub missing: u64,
}

/// The full-stack figures of one run, as numbers (for `full-stack.json` and the table).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FullStackReport {
    /// The policy.
    pub policy: String,
    /// Seconds from the world's start until the robot was armed (start-up, grip, hold).
    pub armed_after_s: Option<f64>,
    /// Control cycles during the scenario.
    pub cycles: usize,
    /// Missed deadlines during the scenario.
    pub overruns: usize,
    /// Wake-up latency of the control cycles, us.
    pub lateness_us: Spread,
    /// Execution time of the control cycles (sink included), us.
    pub execution_us: Spread,
    /// From a JR3 frame's arrival to the first drive RPDO of the cycle that used it, ms.
    pub end_to_end_ms: Spread,
    /// Each bus.
    pub buses: Vec<BusReport>,
    /// The cyclic streams.
    pub streams: Vec<StreamReport>,
    /// JR3 sample pairs the program lost (left, right).
    pub jr3_counter_gaps: [u64; 2],
    /// Laser scans the emulator could not deliver.
    pub laser_scans_dropped: u64,
    /// Control-cycle records lost between the program and the simulator.
    pub cycle_records_lost: u64,
    /// The safety monitor's states.
    pub safety: Vec<SafetyMark>,
    /// Seconds of simulated time (world start to end).
    pub simulated_s: f64,
    /// Seconds of real time.
    pub wall_s: f64,
    /// Seconds of CPU time.
    pub cpu_s: f64,
}

/// Where a run with a CPU hog ran its parts, and when the hog spun.
#[derive(Debug, Clone, PartialEq)]
pub struct HostRecord {
    /// The hog's and the program's CPUs (empty: every CPU).
    pub hog_cpus: Vec<usize>,
    /// The emulated hardware's and the world's CPUs (empty: every CPU), at SCHED_FIFO
    /// [`crate::host::HARDWARE_PRIORITY`].
    pub hardware_cpus: Vec<usize>,
    /// Each hog's start and end.
    pub hog_spans: Vec<(std::time::Instant, std::time::Instant)>,
    /// A hog thread that could not be pinned or prioritised.
    pub hog_error: Option<String>,
    /// CPU time the hogs' threads spent.
    pub hog_cpu: std::time::Duration,
    /// The control thread's CPU and SCHED_FIFO priority.
    pub control_thread: (Option<usize>, i32),
    /// How the program's asynchronous side was scheduled.
    pub program_scheduling: rollator_robot::async_runtime::AsyncScheduling,
}

impl RunRecord {
    /// Seconds since the scenario's start (negative before).
    fn t(&self, at: Instant) -> f64 {
        let zero = self.armed_at.unwrap_or(self.started);
        if at >= zero {
            (at - zero).as_secs_f64()
        } else {
            -(zero - at).as_secs_f64()
        }
    }

    /// The scenario's span: from arming for `duration_s` (or to the end of the run).
    fn span(&self) -> (Instant, Instant) {
        let from = self.armed_at.unwrap_or(self.started);
        let to = (from + Duration::from_secs_f64(self.scenario.duration_s)).min(self.ended);
        (from, to)
    }

    /// The cycles during the scenario.
    fn scenario_cycles(&self) -> impl Iterator<Item = &CycleObservation> {
        let (from, to) = self.span();
        self.cycles
            .iter()
            .filter(move |c| self.armed_at.is_some() && c.start >= from && c.start <= to)
    }

    /// The run as a model-level trace: one record per control cycle from the scenario's start,
    /// the controller's values from the program's report, the true ones from the world.
    pub fn trace(&self) -> Trace {
        let distance = &self.scenario.controller.distance;
        let (d_min, d_max) = (distance.d_min, distance.d_max);
        let mut records = Vec::new();
        let mut latest_feet = f64::NAN;
        for c in self.scenario_cycles() {
            let Some(state) = self.timeline.at_or_before(c.start) else {
                continue;
            };
            if let Some(f) = c.input.feet {
                latest_feet = f.x.hypot(f.y);
            }
            let d = state.distance_m();
            let (feet_x, feet_y) = state.feet.midpoint();
            let r = &c.report;
            records.push(Record {
                t_s: self.t(c.start),
                distance_m: d,
                measured_distance_m: latest_feet,
                h1: d * d - d_max * d_max,
                h2: d_min * d_min - d * d,
                controller_h1: r.h1.h,
                controller_h2: r.h2.h,
                force_n: c.input.force,
                moment_nm: c.input.moment,
                v_nominal_mps: r.nominal.v,
                v_corrective_mps: r.corrective.v,
                v_applied_mps: r.applied.v,
                omega_applied_rad_s: r.applied.omega,
                v_actual_mps: state.v_mps,
                omega_actual_rad_s: state.omega_rad_s,
                corrective: r.h1.mode == ConstraintMode::Corrective
                    || r.h2.mode == ConstraintMode::Corrective,
                stopping: c.stopping,
                robot_x_m: state.pose.x,
                robot_y_m: state.pose.y,
                robot_theta_rad: state.pose.theta,
                feet_x_m: feet_x,
                feet_y_m: feet_y,
            });
        }
        Trace {
            scenario: self.scenario.name.clone(),
            policy: self.policy.name().to_string(),
            dt_s: self.period.as_secs_f64(),
            d_min_m: d_min,
            d_max_m: d_max,
            records,
        }
    }

    /// The first drive RPDO at or after `at` on the drive bus.
    fn rpdo_after(&self, frames: &[TappedFrame], at: Instant) -> Option<Instant> {
        let ids = [self.ids.rpdo(0), self.ids.rpdo(1)];
        let from = frames.partition_point(|f| f.at < at);
        frames[from..]
            .iter()
            .find(|f| ids.contains(&f.id))
            .map(|f| f.at)
    }

    /// The newest JR3 FORCES frame on the sensor bus at or before `at`.
    fn jr3_before(&self, frames: &[TappedFrame], at: Instant) -> Option<Instant> {
        let ids = [self.ids.forces(0), self.ids.forces(1)];
        let upto = frames.partition_point(|f| f.at <= at);
        frames[..upto]
            .iter()
            .rev()
            .find(|f| ids.contains(&f.id))
            .map(|f| f.at)
    }

    /// End-to-end latency of each scenario cycle that read a handle sample: from the JR3
    /// frame's arrival (the newest at the sample's stamp) to the first drive RPDO the cycle
    /// sent, seconds, with the cycle's scenario time.
    pub fn end_to_end(&self) -> Vec<(f64, f64)> {
        let drive = &self.buses[0].frames;
        let sensor = &self.buses[self.buses.len() - 1].frames;
        self.scenario_cycles()
            .filter_map(|c| {
                let stamp = c.handle_stamp?;
                let arrival = self.jr3_before(sensor, stamp + Duration::from_micros(1))?;
                let rpdo = self.rpdo_after(drive, c.start)?;
                Some((self.t(c.start), (rpdo - arrival).as_secs_f64()))
            })
            .collect()
    }

    /// The cyclic streams during the scenario and the frames missing from them.
    pub fn streams(&self) -> Vec<StreamReport> {
        let (from, to) = self.span();
        let drive = &self.buses[0].frames;
        let sensor = &self.buses[self.buses.len() - 1].frames;
        let mut streams = Vec::new();
        for (i, side) in ["left", "right"].into_iter().enumerate() {
            let rpdo = answers(drive, StreamIds::SYNC, self.ids.rpdo(i), from, to);
            streams.push(StreamReport {
                stream: format!("{side} drive RPDO1 per SYNC (the program)"),
                periods: rpdo.triggers,
                missing: rpdo.missing,
            });
            let tpdo = answers(drive, StreamIds::SYNC, self.ids.tpdo(i), from, to);
            streams.push(StreamReport {
                stream: format!("{side} drive TPDO1 per SYNC (the drive)"),
                periods: tpdo.triggers,
                missing: tpdo.missing,
            });
        }
        if self.buses.len() > 1 {
            for (i, side) in ["left", "right"].into_iter().enumerate() {
                let pair = answers(sensor, StreamIds::SYNC, self.ids.forces(i), from, to);
                streams.push(StreamReport {
                    stream: format!("{side} JR3 sample per sensor-bus SYNC (the sensor)"),
                    periods: pair.triggers,
                    missing: pair.missing,
                });
            }
        }
        streams
    }

    /// The full-stack figures as numbers.
    pub fn report(&self) -> FullStackReport {
        let cycles: Vec<&CycleObservation> = self.scenario_cycles().collect();
        let (from, to) = self.span();
        let span = (to - from).as_secs_f64().max(1e-9);
        let buses = self
            .buses
            .iter()
            .map(|b| {
                let inside: Vec<TappedFrame> = b
                    .frames
                    .iter()
                    .filter(|f| f.at >= from && f.at < to)
                    .copied()
                    .collect();
                let bits: f64 = inside.iter().map(|f| f64::from(f.bits)).sum();
                let windows = load_series(&b.frames, b.bitrate, from, to, WINDOW);
                BusReport {
                    bus: b.name.clone(),
                    frames: inside.len(),
                    mean_load_percent: 100.0 * bits / f64::from(b.bitrate) / span,
                    max_load_percent: 100.0 * windows.iter().map(|w| w.1).fold(0.0, f64::max),
                }
            })
            .collect();
        FullStackReport {
            policy: self.policy.name().to_string(),
            armed_after_s: self.armed_at.map(|a| (a - self.started).as_secs_f64()),
            cycles: cycles.len(),
            overruns: cycles.iter().filter(|c| c.overrun).count(),
            lateness_us: Spread::of(
                cycles
                    .iter()
                    .map(|c| c.lateness.as_secs_f64() * 1e6)
                    .collect(),
            ),
            execution_us: Spread::of(
                cycles
                    .iter()
                    .map(|c| c.execution.as_secs_f64() * 1e6)
                    .collect(),
            ),
            end_to_end_ms: Spread::of(self.end_to_end().iter().map(|e| e.1 * 1e3).collect()),
            buses,
            streams: self.streams(),
            jr3_counter_gaps: self.jr3_counter_gaps,
            laser_scans_dropped: self.laser_scans_dropped,
            cycle_records_lost: self.cycles_lost,
            safety: self.safety.clone(),
            simulated_s: (self.ended - self.started).as_secs_f64(),
            wall_s: self.wall.as_secs_f64(),
            cpu_s: self.cpu.as_secs_f64(),
        }
    }

    /// The full-stack figure of this run: latency and execution histograms, bus loads, the
    /// end-to-end latency, missing frames over time, and the safety states.
    pub fn figure(&self) -> Figure {
        let cycles: Vec<&CycleObservation> = self.scenario_cycles().collect();
        let (from, to) = self.span();
        let lateness = histogram(cycles.iter().map(|c| c.lateness.as_secs_f64() * 1e6));
        let execution = histogram(cycles.iter().map(|c| c.execution.as_secs_f64() * 1e6));
        let mut latency = Panel::lines(
            "control thread: wake-up latency and execution time",
            "us",
            "cycles",
            vec![
                Series::styled("wake-up latency", lateness, SeriesStyle::Bars),
                Series::styled("execution (sink included)", execution, SeriesStyle::Points),
            ],
        );
        if cycles
            .iter()
            .all(|c| c.lateness.is_zero() && c.execution.is_zero())
        {
            latency =
                latency.with_note("virtual time: a cycle takes no simulated time (both 0 us)");
        }
        let loads = self
            .buses
            .iter()
            .map(|b| {
                let points = load_series(&b.frames, b.bitrate, from, to, WINDOW)
                    .into_iter()
                    .map(|(at, load)| (self.t(at), 100.0 * load))
                    .collect();
                Series::styled(b.name.clone(), points, SeriesStyle::Steps)
            })
            .collect();
        let e2e: Vec<(f64, f64)> = self
            .end_to_end()
            .into_iter()
            .map(|(t, s)| (t, s * 1e3))
            .collect();
        let e2e_hist = histogram(e2e.iter().map(|e| e.1));
        let missing = self.missing_over_time(from, to);
        let states = [
            SafetyState::Starting,
            SafetyState::Disarmed,
            SafetyState::Armed,
            SafetyState::Stopping,
            SafetyState::Stopped,
            SafetyState::Fault,
        ];
        let level = |s: SafetyState| states.iter().position(|x| *x == s).unwrap_or(0) as f64;
        let mut marks: Vec<(f64, f64)> = self
            .safety
            .iter()
            .map(|m| (m.t_s, level(m.state)))
            .collect();
        if let Some(last) = marks.last().copied() {
            marks.push((self.t(self.ended), last.1));
        }
        let faults: Vec<String> = self.safety.iter().filter_map(|m| m.fault.clone()).collect();
        let mut safety = Panel::lines(
            "safety monitor (from the program's status)",
            "t since armed (s)",
            "",
            vec![Series::styled("state", marks, SeriesStyle::Steps)],
        )
        .with_y_names(states.iter().map(|s| s.name().to_string()).collect());
        if let Some(fault) = faults.first() {
            safety = safety.with_note(format!("fault: {fault}"));
        }
        Figure {
            title: format!(
                "scenario {} ({}): the full stack, {} simulated s in {:.1} s real time",
                self.scenario.name,
                self.policy,
                fmt_s((self.ended - self.started).as_secs_f64()),
                self.wall.as_secs_f64()
            ),
            columns: 3,
            panels: vec![
                latency,
                Panel::lines(
                    "measured bus load (100 ms windows)",
                    "t since armed (s)",
                    "load (%)",
                    loads,
                ),
                Panel::lines(
                    "end to end: JR3 frame arrival -> drive RPDO",
                    "ms",
                    "cycles",
                    vec![Series::styled("latency", e2e_hist, SeriesStyle::Bars)],
                ),
                Panel::lines(
                    "end-to-end latency over the run",
                    "t since armed (s)",
                    "ms",
                    vec![Series::styled("per cycle", e2e, SeriesStyle::Points)],
                ),
                Panel::lines(
                    "frames missing from the cyclic streams (cumulative)",
                    "t since armed (s)",
                    "frames",
                    missing,
                ),
                safety,
            ],
        }
    }

    /// Per cyclic stream, the cumulative count of periods without its frame, over time.
    fn missing_over_time(&self, from: Instant, to: Instant) -> Vec<Series> {
        let drive = &self.buses[0].frames;
        let sensor = &self.buses[self.buses.len() - 1].frames;
        let mut streams: Vec<(String, &[TappedFrame], u32)> = vec![
            ("left RPDO1".into(), drive, self.ids.rpdo(0)),
            ("right RPDO1".into(), drive, self.ids.rpdo(1)),
            ("left TPDO1".into(), drive, self.ids.tpdo(0)),
            ("right TPDO1".into(), drive, self.ids.tpdo(1)),
        ];
        if self.buses.len() > 1 {
            streams.push(("left JR3".into(), sensor, self.ids.forces(0)));
            streams.push(("right JR3".into(), sensor, self.ids.forces(1)));
        }
        streams
            .into_iter()
            .map(|(name, frames, id)| {
                let mut points = vec![(self.t(from), 0.0)];
                let mut at = from;
                while at < to {
                    let next = (at + WINDOW).min(to);
                    let c = answers(frames, StreamIds::SYNC, id, from, next);
                    points.push((self.t(next), c.missing as f64));
                    at = next;
                }
                Series::styled(name, points, SeriesStyle::Steps)
            })
            .collect()
    }
}

/// The window of the load and missing-frame series.
const WINDOW: Duration = Duration::from_millis(100);

fn fmt_s(s: f64) -> String {
    format!("{s:.1}")
}

/// A histogram of `values` in 30 bins over their range: `(bin centre, count)`.
fn histogram(values: impl Iterator<Item = f64>) -> Vec<(f64, f64)> {
    let values: Vec<f64> = values.filter(|v| v.is_finite()).collect();
    if values.is_empty() {
        return Vec::new();
    }
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if hi - lo < 1e-12 {
        return vec![(lo, values.len() as f64)];
    }
    const BINS: usize = 30;
    let width = (hi - lo) / BINS as f64;
    let mut counts = [0usize; BINS];
    for v in &values {
        let i = (((v - lo) / width) as usize).min(BINS - 1);
        counts[i] += 1;
    }
    counts
        .iter()
        .enumerate()
        .map(|(i, &n)| (lo + (i as f64 + 0.5) * width, n as f64))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_and_histogram_of_values() {
        let s = Spread::of((1..=100).map(f64::from).collect());
        assert_eq!((s.count, s.median, s.p99, s.max), (100, 51.0, 99.0, 100.0));
        let h = histogram([1.0, 1.0, 2.0, 4.0].into_iter());
        assert_eq!(h.len(), 30);
        assert_eq!(h.iter().map(|b| b.1).sum::<f64>(), 4.0);
        assert_eq!(histogram([3.0, 3.0].into_iter()), vec![(3.0, 2.0)]);
    }
}
