//! The fault matrix on the full stack (what `rollator faults` prints and docs/faults.md
//! shows): every scenario of `sim/scenarios/faults/`, one after the other in this process, on
//! the in-process bus in virtual time. Each row is held to its stated bounds
//! (`rollator_world::matrix`): detection within the configured bound plus 10 ms, standstill
//! within the detection (or the drive's own watchdog) plus the stop's ramp plus 250 ms, no
//! deceleration above the stop's own (a quick stop: the drives' ramp plus 2.5 %), no band
//! violation above 20 mm, and a flight recording of the stop with nothing lost that covers it.
//!
//! Where a fault leaves a drive unpowered (its fault state, a reboot, the master's disabling
//! of a drive whose heartbeat it lost), the drive's holding brake keeps the wheel against the
//! user's push: those rows are held to every bound too, and to the fact that a drive was left
//! unpowered (see docs/faults.md).
//!
//! The program killed (SIGKILL) and stopped (SIGTERM) are process-level faults, tested on vcan
//! with the `rollator run` binary in `tests/vcan_robot.rs`
//! (`rollator_run_exits_0_on_sigterm_and_a_killed_one_is_stopped_by_the_drives_watchdog`).

use std::path::{Path, PathBuf};

use rollator_sim::FaultKind;
use rollator_world::matrix::{self, FaultRow};

fn faults_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/scenarios/faults")
}

/// The faults whose reaction leaves a drive unpowered (CiA 402 *Fault* after the fault
/// reaction's ramp; *Switch on disabled* after a reboot; disabled by the master when its
/// heartbeat is lost).
fn leaves_a_drive_unpowered(kind: &FaultKind) -> bool {
    matches!(
        kind,
        FaultKind::DriveEmcy { .. }
            | FaultKind::DriveReboot { .. }
            | FaultKind::HeartbeatLost { .. }
    )
}

#[test]
fn every_fault_of_the_matrix_stops_the_robot_within_its_bounds() {
    let work = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fault-matrix");
    let files = matrix::scenario_files(&faults_dir()).unwrap();
    // One scenario per fault kind of the issue that runs in process (all but the process
    // level ones, see the module docs).
    assert_eq!(files.len(), 21, "{files:?}");
    let mut rows: Vec<FaultRow> = Vec::new();
    let mut failures = Vec::new();
    for file in &files {
        let scenario = rollator_sim::Scenario::load(file).unwrap();
        let kind = scenario.faults()[0].kind;
        let (row, _) =
            matrix::run_scenario(file, &work).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        if leaves_a_drive_unpowered(&kind) && row.unpowered.is_empty() {
            failures.push(format!(
                "{}: expected a drive left unpowered (its brake holding), none was (update the test and docs/faults.md)",
                row.fault
            ));
        }
        for problem in row.problems() {
            failures.push(format!("{}: {problem}", row.fault));
        }
        rows.push(row);
    }
    println!("{}", matrix::markdown(&rows));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
