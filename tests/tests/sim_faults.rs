//! The fault matrix on the full stack (what `rollator faults` prints and docs/faults.md
//! shows): every scenario of `sim/scenarios/faults/`, one after the other in this process, on
//! the in-process bus in virtual time. Each row is held to its stated bounds
//! (`rollator_world::matrix`): detection within the configured bound plus 10 ms, standstill
//! within the detection (or the drive's own watchdog) plus the stop's ramp plus 250 ms, no
//! deceleration above the stop's own (a quick stop: the robot's `drives.quick_stop_mps2`, which
//! the program writes the drives' ramp below; without one, the drives' ramp plus 2.5 %), no band
//! violation above 20 mm, and a flight recording of the stop with nothing lost that covers it.
//!
//! Where a fault leaves a drive unpowered (its fault state, a reboot, the master's disabling
//! of a drive whose heartbeat it lost), the drive's holding brake keeps the wheel against the
//! user's push: those rows are held to every bound too, and to the fact that a drive was left
//! unpowered (see docs/faults.md).
//!
//! The program stopped (SIGTERM: its controlled shutdown, which ends with the drives
//! disabled, their brakes holding as in the rows above) and killed (SIGKILL: in
//! process, `RunningRobot::kill`) are rows too: the killed one must be stopped by the drives'
//! own watchdog, with nothing from the program after the kill. The real signals are also
//! tested on vcan with the `rollator run` binary in `tests/vcan_robot.rs`
//! (`rollator_run_exits_0_on_sigterm_and_a_killed_one_is_stopped_by_the_drives_watchdog`).
//!
//! The CPU hog (`24-host-cpu-hog.toml`) has a test of its own: it runs in real time (a hog
//! takes no virtual time), the emulated devices and the world on a runtime of their own at
//! SCHED_FIFO 70 away from the hog's CPU, the program beside the hog as `rollator run` makes
//! it: its asynchronous side at `async_runtime.priority` (SCHED_FIFO 40), its control thread at
//! SCHED_FIFO 80. A hog at normal priority needs no stop: the robot must stay armed, keep the
//! band, and the control thread must never miss `safety.max_consecutive_overruns` (3)
//! deadlines in a row; were it to stop, the stop is held to the bounds of every other row.
//! It needs SCHED_FIFO (root, as CI runs): without, it fails saying so. Under nextest it takes
//! every test slot (`.config/nextest.toml`), so that no other test runs beside it. A run in
//! which the host stalled the control thread (woken more than 5 ms late: nothing beside it
//! can do that to a SCHED_FIFO 80 thread, this VM can) does not test the hog: it is run
//! again, at most 3 times, each such run printed. Before the
//! asynchronous side ran at SCHED_FIFO, it shared the hog's CPU at its weight and stopped the
//! robot on stale feedback in about 1 run in 5 (docs/faults.md, "The CPU hog row").

use std::path::{Path, PathBuf};
use std::time::Duration;

use rollator_robot::AsyncRuntime;
use rollator_robot::Fault;
use rollator_robot::async_runtime::AsyncScheduling;
use rollator_sim::FaultKind;
use rollator_world::RunRecord;
use rollator_world::matrix::{self, FaultRow, MatrixError};
use rollator_world::run::RunError;

fn faults_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/scenarios/faults")
}

/// The faults whose reaction leaves a drive unpowered (CiA 402 *Fault* after the fault
/// reaction's ramp; *Switch on disabled* after a reboot; disabled by the master when its
/// heartbeat is lost; both disabled by the program's shutdown on SIGTERM).
fn leaves_a_drive_unpowered(kind: &FaultKind) -> bool {
    matches!(
        kind,
        FaultKind::DriveEmcy { .. }
            | FaultKind::DriveReboot { .. }
            | FaultKind::HeartbeatLost { .. }
            | FaultKind::Sigterm
    )
}

/// What only the program's own faults show: SIGTERM ran the shutdown `rollator run` runs; a
/// killed program was stopped by the drives' watchdog, not by itself.
fn program_problems(kind: &FaultKind, row: &FaultRow) -> Vec<String> {
    let mut problems = Vec::new();
    let Some(program) = &row.program else {
        if matches!(kind, FaultKind::Sigterm | FaultKind::Sigkill) {
            problems.push("no figures of the program's end".to_string());
        }
        return problems;
    };
    match kind {
        FaultKind::Sigterm => {
            let report = program.shutdown.as_ref();
            if !report.is_some_and(|r| {
                r.drives_disabled && r.nmt_stopped && r.master_stopped && r.recording.is_some()
            }) {
                problems.push(format!("not the full shutdown: {report:?}"));
            }
            if row.stop.is_some() {
                problems.push(format!("not a controlled stop: {:?}", row.stop));
            }
        }
        FaultKind::Sigkill => {
            // Stopped by the drives themselves: both watchdogs fired within their timeout,
            // both drives hold in their quick stop (0x6007 = 3), and the program sent nothing
            // that could have stopped them.
            let bound = row.detection_bound + matrix::DETECTION_MARGIN;
            if !program
                .drive_watchdog
                .iter()
                .all(|w| w.is_some_and(|w| w <= bound))
            {
                problems.push(format!(
                    "drives' watchdog {:?}, bound {bound:?}",
                    program.drive_watchdog
                ));
            }
            if program.frames_after.0 != 0 || !row.unpowered.is_empty() {
                problems.push(format!(
                    "not the watchdog's stop: {} frames from the program, {:?} unpowered",
                    program.frames_after.0, row.unpowered
                ));
            }
            if row.state.is_some() || program.shutdown.is_some() {
                problems.push("the killed program still reacted".to_string());
            }
        }
        _ => problems.push("program figures on a fault that is not the program's".to_string()),
    }
    problems
}

fn is_cpu_hog(kind: &FaultKind) -> bool {
    matches!(kind, FaultKind::CpuHog { .. })
}

/// Runs the fault scenarios whose first fault `select` takes, holding each row to its
/// bounds; returns the rows.
fn run_rows(select: fn(&FaultKind) -> bool, work: &str) -> Vec<FaultRow> {
    let work = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(work);
    let files = matrix::scenario_files(&faults_dir()).unwrap();
    // One scenario per fault kind of the issue that runs in process.
    assert_eq!(files.len(), 24, "{files:?}");
    let mut rows: Vec<FaultRow> = Vec::new();
    let mut failures = Vec::new();
    for file in &files {
        let scenario = rollator_sim::Scenario::load(file).unwrap();
        let kind = scenario.faults()[0].kind;
        if !select(&kind) {
            continue;
        }
        let (row, record) =
            matrix::run_scenario(file, &work).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        failures.extend(judge(&kind, &row, &record));
        rows.push(row);
    }
    println!("{}", matrix::markdown(&rows));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    rows
}

/// Every problem of a row, each naming its fault.
fn judge(kind: &FaultKind, row: &FaultRow, record: &RunRecord) -> Vec<String> {
    let mut problems = Vec::new();
    if leaves_a_drive_unpowered(kind) && row.unpowered.is_empty() {
        problems.push(
            "expected a drive left unpowered (its brake holding), none was (update the test and docs/faults.md)"
                .to_string(),
        );
    }
    problems.extend(row.problems());
    problems.extend(program_problems(kind, row));
    problems.extend(host_problems(kind, row, record.cycles_lost));
    problems
        .into_iter()
        .map(|problem| format!("{}: {problem}", row.fault))
        .collect()
}

/// What only the CPU hog's row shows: it ran with a hog, the control thread ran through it,
/// and the run lost no cycle record (its own loop was not starved either).
fn host_problems(kind: &FaultKind, row: &FaultRow, cycles_lost: u64) -> Vec<String> {
    let mut problems = Vec::new();
    match (&row.host, is_cpu_hog(kind)) {
        (None, true) => problems.push("not run with a CPU hog".to_string()),
        (Some(host), true) if host.during.cycles == 0 => {
            problems.push("no control cycle during the hog".to_string())
        }
        (Some(host), true)
            if host.program_scheduling
                != AsyncScheduling::Fifo(AsyncRuntime::default().priority) =>
        {
            problems.push(format!(
                "the program's asynchronous side ran {:?}, not as rollator run runs it",
                host.program_scheduling
            ))
        }
        (Some(_), false) => problems.push("host figures on a fault that is no hog".to_string()),
        _ => {}
    }
    if is_cpu_hog(kind) && cycles_lost != 0 {
        problems.push(format!("{cycles_lost} cycle records lost by the run"));
    }
    problems
}

#[test]
fn every_fault_of_the_matrix_stops_the_robot_within_its_bounds() {
    let rows = run_rows(|kind| !is_cpu_hog(kind), "fault-matrix");
    assert_eq!(rows.len(), 23);
}

/// A wake-up of the control thread later than this is a stall of its CPU below the scheduler:
/// the control thread is SCHED_FIFO 80, the highest priority on its CPU, and neither a
/// SCHED_OTHER hog nor the program's asynchronous side (SCHED_FIFO 40) can hold it off; its
/// wake-ups are 0.05 to 3 ms late at worst otherwise (docs/faults.md, "The CPU hog row").
/// This VM stalls whole CPUs for 5 to 100 ms at times.
const HOST_STALL: Duration = Duration::from_millis(5);

/// Runs of the hog's row made before it counts as not run: a run during which the host
/// stalled the control thread does not test the hog.
const HOG_ATTEMPTS: usize = 3;

#[test]
fn a_cpu_hog_beside_the_program_leaves_the_robot_armed_or_stops_it_within_bounds() {
    let work = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fault-matrix-hog");
    let files = matrix::scenario_files(&faults_dir()).unwrap();
    let file = files
        .iter()
        .find(|f| is_cpu_hog(&rollator_sim::Scenario::load(f).unwrap().faults()[0].kind))
        .expect("a CPU hog scenario");
    let kind = rollator_sim::Scenario::load(file).unwrap().faults()[0].kind;
    // "control thread: N consecutive missed deadlines", whatever N.
    let overruns = Fault::Overruns { consecutive: 0 }.to_string();
    let overruns = overruns
        .split_once(" 0 ")
        .expect("the count in the text")
        .1
        .to_string();
    let mut stalled = Vec::new();
    for attempt in 1..=HOG_ATTEMPTS {
        let outcome = matrix::run_scenario(file, &work.join(format!("attempt-{attempt}")));
        let (row, record) = match outcome {
            // Not armed: only missed deadlines of the control thread are the host's.
            Err(MatrixError::Run { source, .. }) if matches!(&*source, RunError::NotArmed { fault: Some(fault), .. } if fault.contains(&overruns)) =>
            {
                stalled.push(format!("attempt {attempt}: {source}"));
                continue;
            }
            Err(error) => panic!("{}: {error}", file.display()),
            Ok(run) => run,
        };
        println!("{}", matrix::markdown(std::slice::from_ref(&row)));
        let problems = judge(&kind, &row, &record);
        if problems.is_empty() {
            for note in &stalled {
                println!("not counted, the host stalled the control thread: {note}");
            }
            return;
        }
        let held_off = record
            .cycles
            .iter()
            .map(|c| c.lateness)
            .max()
            .unwrap_or_default();
        assert!(
            held_off > HOST_STALL,
            "{} (the control thread was at most {held_off:?} late: not a stall of the host)",
            problems.join("\n")
        );
        stalled.push(format!(
            "attempt {attempt}: {} (the control thread was held off {held_off:?})",
            problems.join("; ")
        ));
    }
    panic!(
        "the host stalled the control thread in each of {HOG_ATTEMPTS} runs: the row was not run\n{}",
        stalled.join("\n")
    );
}
