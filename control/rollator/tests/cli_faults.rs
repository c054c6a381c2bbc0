//! The `rollator faults` command as a user runs it.

use std::path::Path;
use std::process::Command;

/// A scenario that cannot run is named with its error, and the rows of the others are still
/// printed and written (nothing measured is lost); the exit status says the matrix failed. The
/// broken one comes first: the run goes on past it.
#[test]
fn a_scenario_that_cannot_run_is_named_and_the_other_rows_are_kept() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("faults_not_run");
    let _ = std::fs::remove_dir_all(&dir);
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sim/scenarios/faults");
    std::fs::copy(
        shipped.join("20-control-stall.toml"),
        scenarios.join("02-control-stall.toml"),
    )
    .unwrap();
    let broken = std::fs::read_to_string(shipped.join("20-control-stall.toml"))
        .unwrap()
        .replace("kind = \"stall\"", "kind = \"melted\"");
    std::fs::write(scenarios.join("01-broken.toml"), broken).unwrap();
    let out = dir.join("out");

    let output = Command::new(env!("CARGO_BIN_EXE_rollator"))
        .arg("faults")
        .arg(&scenarios)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    let table = std::fs::read_to_string(out.join("faults.md")).unwrap();
    assert!(
        table.contains("| control thread stalled 50 ms |"),
        "the measured row is kept: {table}"
    );
    let not_run = table.split("Not run:").nth(1).expect(&table);
    assert!(
        not_run.contains("01-broken.toml") && not_run.contains("melted"),
        "the broken scenario is named with its error: {not_run}"
    );
    assert!(stderr.contains("1 of 2 scenarios not run"), "{stderr}");
}
