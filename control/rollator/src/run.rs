//! `rollator run --config FILE`: the robot's full stack in one process (the work is in
//! `rollator_robot::start`). Exit status 0 after a clean shutdown (SIGINT/SIGTERM), 2 for a
//! refused configuration (the systemd unit does not restart on it), 1 for a failed start-up or
//! shutdown.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, ValueEnum};
use rollator_robot::{LogFormat, Platform, RobotConfig, error_chain, logging};

/// `rollator run`.
#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  rollator run --config /etc/rollator/rollator.toml\n  \
                  RUST_LOG=rollator_robot=debug rollator run --config rollator.toml --log-format json"
)]
pub struct RunArgs {
    /// The robot's configuration file (TOML; `rollator config defaults` prints one).
    #[arg(long)]
    config: PathBuf,
    /// Log output [default: the configuration's diagnostics.log_format]: text on a terminal,
    /// JSON lines, or the systemd journal.
    #[arg(long, value_enum)]
    log_format: Option<Format>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Format {
    Text,
    Json,
    Journald,
}

/// Runs the robot program until SIGINT or SIGTERM.
pub fn run(args: RunArgs) -> ExitCode {
    let config = match RobotConfig::load(&args.config) {
        Ok(config) => config,
        Err(error) => {
            eprintln!("error: {}", error_chain(&error));
            return ExitCode::from(2);
        }
    };
    let format = match args.log_format {
        Some(Format::Text) => LogFormat::Text,
        Some(Format::Json) => LogFormat::Json,
        Some(Format::Journald) => LogFormat::Journald,
        None => config.diagnostics.log_format,
    };
    if let Err(error) = logging::init(format, &config.diagnostics.filter) {
        eprintln!("error: {}", error_chain(&error));
        return ExitCode::from(2);
    }
    let runtime = match rollator_robot::async_runtime::build_async_runtime(
        &config,
        "rollator-async",
        || {},
    ) {
        Ok(made) => {
            tracing::info!(scheduling = ?made.scheduling, threads = config.async_runtime.worker_threads, "asynchronous side's runtime");
            made.runtime
        }
        Err(error) => {
            tracing::error!(error = %error_chain(&error), "cannot start the asynchronous side");
            return ExitCode::FAILURE;
        }
    };
    runtime.block_on(async {
        let robot = match rollator_robot::start(config, Platform::hardware()).await {
            Ok(robot) => robot,
            Err(error) => {
                tracing::error!(error = %error_chain(&error), "start-up failed");
                return ExitCode::from(error.exit_code());
            }
        };
        match robot.run_until_signal().await {
            Ok(report) if report.master_stopped && report.nmt_stopped => ExitCode::SUCCESS,
            Ok(report) => {
                tracing::error!(?report, "the drives' master did not confirm its shutdown");
                ExitCode::FAILURE
            }
            Err(error) => {
                tracing::error!(error = %error_chain(&error), "shutdown failed");
                ExitCode::FAILURE
            }
        }
    })
}
