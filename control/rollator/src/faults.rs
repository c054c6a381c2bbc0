//! `rollator faults [DIR]`: every fault scenario of `DIR` (default `sim/scenarios/faults`) on
//! the full stack (the in-process bus, virtual time; a CPU hog's scenario in real time, with
//! SCHED_FIFO: run as root), one after the other in this process;
//! the fault matrix (detection, reaction, standstill, deceleration, band violation, flight
//! recording, each against its bound) printed as Markdown and written to `OUT/faults.md`.
//! Exits 1 when a row breaks a bound or a scenario cannot run (named under "Not run:", the
//! other rows kept).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use rollator_world::matrix::{self, FaultRow};

/// Arguments of `rollator faults`.
#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  rollator faults\n  rollator faults sim/scenarios/faults --out target/faults"
)]
pub struct FaultsArgs {
    /// Directory of fault scenarios (TOML files with `[[fault]]` entries), run in name order.
    #[arg(default_value = "sim/scenarios/faults")]
    dir: PathBuf,
    /// Output directory: faults.md, and each run's flight recordings [default:
    /// target/faults-out].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also print, per run, the safety states and the robot's speed every 50 ms from the
    /// fault on.
    #[arg(long)]
    details: bool,
}

/// Runs `rollator faults`.
pub fn run(args: FaultsArgs) -> ExitCode {
    crate::emulate::init_logging("warn");
    match faults(args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {}", crate::sim::chain(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}

fn faults(args: FaultsArgs) -> Result<bool, Box<dyn std::error::Error>> {
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("target/faults-out"));
    std::fs::create_dir_all(&out).map_err(|e| format!("creating {}: {e}", out.display()))?;
    let files = matrix::scenario_files(&args.dir)?;
    if files.is_empty() {
        return Err(format!("no *.toml fault scenarios in {}", args.dir.display()).into());
    }
    let details = args.details;
    let mut rows: Vec<FaultRow> = Vec::new();
    // A scenario that cannot run (the CPU hog's without SCHED_FIFO, say) is named and the
    // others go on: the rows measured are printed and written, and the exit status fails.
    let mut not_run: Vec<String> = Vec::new();
    for (i, file) in files.iter().enumerate() {
        eprintln!("[{}/{}] {}", i + 1, files.len(), file.display());
        let (row, record) = match matrix::run_scenario(file, &out) {
            Ok(run) => run,
            Err(e) => {
                let line = crate::sim::chain(&e);
                eprintln!("  not run: {line}");
                not_run.push(line);
                continue;
            }
        };
        if details {
            print_details(&record);
        }
        for problem in row.problems() {
            eprintln!("  {}: {problem}", row.fault);
        }
        rows.push(row);
    }
    let mut table = matrix::markdown(&rows);
    if !not_run.is_empty() {
        table.push_str("\nNot run:\n\n");
        for line in &not_run {
            table.push_str(&format!("* {line}\n"));
        }
    }
    println!("{table}");
    let path = out.join("faults.md");
    std::fs::write(&path, &table).map_err(|e| format!("writing {}: {e}", path.display()))?;
    eprintln!("wrote {}", path.display());
    if !not_run.is_empty() {
        eprintln!("{} of {} scenarios not run", not_run.len(), files.len());
    }
    Ok(not_run.is_empty() && rows.iter().all(|r| r.problems().is_empty()))
}

fn print_details(record: &rollator_world::RunRecord) {
    for mark in &record.safety {
        eprintln!(
            "  t = {:7.3} s  {}{}",
            mark.t_s,
            mark.state,
            mark.fault
                .as_ref()
                .map(|f| format!(": {f}"))
                .unwrap_or_default()
        );
    }
    let (Some(fault), Some(armed)) = (record.faults.first(), record.armed_at) else {
        return;
    };
    eprintln!("  fault at t = {:.3} s", (fault.at - armed).as_secs_f64());
    let mut next = fault.at;
    for state in record.timeline.states() {
        if state.at >= next {
            next = state.at + std::time::Duration::from_millis(50);
            eprintln!(
                "  t = {:7.3} s  v = {:+.3} m/s  wheels = [{:+.2}, {:+.2}] rad/s  d = {:.3} m",
                (state.at - armed).as_secs_f64(),
                state.v_mps,
                state.wheel_speed_rad_s[0],
                state.wheel_speed_rad_s[1],
                state.distance_m()
            );
        }
    }
}
