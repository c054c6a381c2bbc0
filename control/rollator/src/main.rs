//! The `rollator` command.
//!
//! `rollator scenario FILE` runs a model-level scenario (see `sim/scenarios/`) under each
//! switching policy, prints a summary table and writes CSV, PNG and SVG files.

mod check;
#[cfg(feature = "sim")]
mod emulate;
#[cfg(feature = "sim")]
mod faults;
mod replay;
mod robot_cli;
mod run;
#[cfg(feature = "sim")]
mod sim;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use rollator_sim::{PolicyChoice, Scenario, experiment, trace};

mod sweep;

#[derive(Debug, Parser)]
#[command(
    name = "rollator",
    version,
    about = "Active rollator control stack and simulator"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a model-level simulation scenario (no devices, virtual time) under one or more
    /// supervision policies and compare them.
    #[command(
        long_about = "Run a model-level simulation scenario (no devices, virtual time) under one or \
more supervision policies and compare them.\n\n\
Prints one row per policy: max constraint violation (m), time outside [d_min, d_max] (s), \
switches between nominal and corrective control, jumps of the applied velocity, time in a \
controlled stop, min/max distance, max speed and acceleration. Writes <name>-<policy>.csv, \
summary.json and <name>-figure.png/.svg (layout of the paper's Fig. 4) into --out.",
        after_help = "Example:\n  rollator scenario sim/scenarios/paper-fig4.toml --policy all --out docs/"
    )]
    Scenario {
        /// Scenario file (TOML), e.g. sim/scenarios/paper-fig4.toml.
        file: PathBuf,
        /// Policies to run: all, or a comma-separated list of nominal, classical, modified,
        /// smooth (smooth = the controller's non-switching barrier policy).
        #[arg(long, default_value = "all", value_delimiter = ',', value_parser = parse_policy)]
        policy: Vec<PolicySelection>,
        /// Output directory [default: target/scenario-out/NAME, NAME being the scenario's name].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the summary as JSON on stdout instead of the table.
        #[arg(long)]
        json: bool,
        /// Skip the PNG/SVG figures (CSV and summary.json are still written).
        #[arg(long)]
        no_plots: bool,
    },
    /// `config check|defaults` and `status`: the robot program's configuration and state.
    #[command(flatten)]
    Robot(robot_cli::RobotCommand),
    /// Is this PC ready for the robot? Real-time kernel, timers, CPUs, limits, a latency
    /// sample, the CAN interfaces and the devices: a pass / warn / fail table with the fixes;
    /// exit status 0 only when nothing fails.
    Check(check::CheckArgs),
    /// Run the robot: every device, the hard-deadline control thread and the safety monitor,
    /// until SIGINT or SIGTERM (then a controlled stop, the drives disabled and NMT-stopped).
    /// Exit status 0 after a clean stop, 2 for a refused configuration, 1 for a failed start-up.
    Run(run::RunArgs),
    /// Robustness sweep of the supervision: latency 0-50 ms, noise 0-10 mm, wheel time constant
    /// 10-80 ms, sensor rate 10-120 Hz; per policy the worst case over seeds (peak violation,
    /// time beyond 1 mm and 5 mm, switches, largest velocity step, stability), as a Markdown
    /// table.
    Sweep(sweep::SweepArgs),
    /// One emulated device for outside tools, until Ctrl-C: CiA 402 drives or a JR3 sensor on
    /// a SocketCAN interface, a Hokuyo laser on a pty; logs what it sees.
    #[cfg(feature = "sim")]
    Emulate(emulate::EmulateArgs),
    /// Run a scenario on the full stack: the robot program (what `rollator run` runs) against
    /// emulated drives, JR3 sensors and laser on the wire, closed through a simulated world
    /// with the scenario's user; the same table, CSV, JSON and figures as `rollator scenario`,
    /// plus latency, bus load, end-to-end latency, dropped frames and safety events.
    #[cfg(feature = "sim")]
    Sim(sim::SimArgs),
    /// Run every fault scenario of a directory (default sim/scenarios/faults) on the full
    /// stack, in virtual time (a CPU hog's in real time, needing SCHED_FIFO), and print the
    /// fault matrix: detection time, reaction, time to standstill, largest deceleration, peak
    /// band violation and the flight recording, each against its bound (exit 1 if one is
    /// broken); written to OUT/faults.md.
    #[cfg(feature = "sim")]
    Faults(faults::FaultsArgs),
    /// Replay a flight recording (a directory under recorder.directory): the controller stepped
    /// again on every recorded input from the recording's controller snapshot, every report and
    /// wheel command checked bit for bit against the record (exit 1 if one differs), and the
    /// figures of `rollator scenario` drawn from it.
    Replay(replay::ReplayArgs),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum PolicySelection {
    All,
    One(PolicyChoice),
}

fn parse_policy(s: &str) -> Result<PolicySelection, String> {
    match s {
        "all" => Ok(PolicySelection::All),
        "barrier" => Ok(PolicySelection::One(PolicyChoice::Smooth)),
        other => other.parse().map(PolicySelection::One),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Scenario {
            file,
            policy,
            out,
            json,
            no_plots,
        } => match run_scenario(&file, &policy, out, json, no_plots) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        },
        Command::Robot(command) => robot_cli::run(command),
        Command::Check(args) => check::run(args),
        Command::Run(args) => run::run(args),
        #[cfg(feature = "sim")]
        Command::Emulate(args) => emulate::run(args),
        #[cfg(feature = "sim")]
        Command::Sim(args) => sim::run_sim(args),
        #[cfg(feature = "sim")]
        Command::Faults(args) => faults::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Sweep(args) => match sweep::run(args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        },
    }
}

fn run_scenario(
    file: &std::path::Path,
    selection: &[PolicySelection],
    out: Option<PathBuf>,
    json: bool,
    no_plots: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    let scenario = Scenario::load(file)?;
    let mut policies: Vec<PolicyChoice> = if selection.contains(&PolicySelection::All) {
        PolicyChoice::ALL.to_vec()
    } else {
        selection
            .iter()
            .filter_map(|s| match s {
                PolicySelection::One(p) => Some(*p),
                PolicySelection::All => None,
            })
            .collect()
    };
    policies.sort();
    policies.dedup();
    let traces = experiment::run_policies(&scenario, &policies)?;
    let summaries: Vec<_> = traces.iter().map(|t| t.summary()).collect();
    let out = out.unwrap_or_else(|| PathBuf::from("target/scenario-out").join(&scenario.name));
    let outputs = experiment::write_outputs(&out, &traces, !no_plots)?;
    if json {
        println!("{}", trace::summaries_json(&summaries));
    } else {
        println!(
            "scenario {} ({} s, seed {}), band [{}, {}] m",
            scenario.name,
            scenario.duration_s,
            scenario.seed,
            scenario.controller.distance.d_min,
            scenario.controller.distance.d_max
        );
        print!("{}", trace::summary_table(&summaries));
    }
    for path in outputs
        .csv
        .iter()
        .chain(&outputs.summary_json)
        .chain(&outputs.figures)
    {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
