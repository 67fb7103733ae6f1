//! The `bgbg` command line: the command tree (clap) and its dispatch to the
//! rooms that do the work ([`crate::cell`], [`crate::recording`],
//! [`crate::experiments`], the view).

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use crate::experiments::bench;
use crate::{cell, experiments, recording};

pub use crate::experiments::run::EXIT_NOT_ASSEMBLED;

/// BGBG: decentralised gradient-based planning for bimanual assembly. The cell: `launch` starts
/// a cell, one process per role and arm, and supervises it; `status`, `spy`, the latched e-stop
/// (`estop`, `estop --reset`), an arm's `fault-reset` and `goals record` are the tools of a
/// running cell. Recording: `record` a cell's bus to an MCAP file, `inspect` one, `replay` it.
/// Experiments: `run` (one simulated assembly in one process), `bench` (the paper's experiments
/// and the cell's benchmarks) and `report` (the paper's evaluation from run directories). The
/// view: `view` shows a cell, live or recorded, in Rerun (the `view` feature).
#[derive(Debug, Parser)]
#[command(name = "bgbg", version, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Sub-commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    // The cell: its launcher and the tools of a running cell.
    /// Start a whole simulated cell, one process per role and arm, and supervise it.
    Launch(cell::launch::LaunchArgs),
    /// Print every process's JSON status (with the e-stop each latch holder has, `estop`).
    Status(cell::status::StatusArgs),
    /// Print decoded samples of a running cell.
    Spy(cell::spy::SpyArgs),
    /// Engage the running cell's latched e-stop, or release it with `--reset`, and confirm that
    /// every latch holder has it (`docs/deploy.md`).
    #[command(name = "estop")]
    EStop(cell::estop::EStopArgs),
    /// Ask an arm's bridge to reset its controller's fault (`docs/deploy.md`).
    FaultReset(cell::fault_reset::FaultResetArgs),
    /// Goal sets: record the current component poses as goals.
    #[command(subcommand)]
    Goals(GoalsCommand),
    /// Calibrate a running cell from AprilTags: cameras, arm bases, pan/tilt heads
    /// (`docs/calibration.md`).
    #[command(subcommand)]
    Calibrate(crate::calibrate::CalibrateCommand),
    // Recording.
    /// Record a cell's bus to an MCAP file until SIGINT or SIGTERM (`docs/recording.md`).
    Record(recording::record::RecordArgs),
    /// What an MCAP recording holds: counts per key, time spans, gaps, decode errors.
    Inspect(recording::inspect::InspectArgs),
    /// Publish a recording's messages again at their recorded pace (`docs/recording.md`).
    Replay(recording::replay::ReplayArgs),
    // Experiments.
    /// One simulated assembly in one process (all arms, the agents' planner).
    Run(experiments::run::RunArgs),
    /// The paper's experiments.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The paper's evaluation from run directories: Table I, the error violins, the loss
    /// staircase and the planning-time boxes (`docs/report.md`).
    Report(experiments::report::ReportArgs),
    // The view.
    /// Show a cell, live or from a recording, in Rerun's 3D viewer, or save it as an `.rrd` file
    /// (`docs/view.md`; needs `cargo build -p deploy --features view`).
    #[cfg(feature = "view")]
    View(crate::view::ViewArgs),
    /// Show a cell in Rerun: this `bgbg` was built without the `view` feature.
    #[cfg(not(feature = "view"))]
    View(ViewUnavailable),
}

/// `bgbg view` in a `bgbg` built without the `view` feature: any arguments,
/// and an error that says how to build it.
#[cfg(not(feature = "view"))]
#[derive(Debug, Clone, clap::Args)]
pub struct ViewUnavailable {
    /// `bgbg view`'s options (`docs/view.md`).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<String>,
}

/// `bgbg goals ...`.
#[derive(Debug, Subcommand)]
pub enum GoalsCommand {
    /// Store the current component poses of a running cell as a goal set.
    Record(cell::goals::RecordArgs),
}

/// `bgbg bench ...`.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Convergence over many random initial states (paper: 50 runs).
    Convergence(bench::convergence::ConvergenceArgs),
    /// Planning time per component and per tick.
    Timing(bench::timing::TimingArgs),
    /// Assembly over a family of scenario variants (a directory of scenario
    /// files), one summary line each.
    Variants(bench::variants::VariantsArgs),
    /// How fast the e-stop stops a running cell: from `bgbg estop` to each
    /// bridge's last moving command (`docs/kinova.md`).
    Estop(bench::estop::EstopBenchArgs),
    /// Replanning latency across processes beside the bus's own latency.
    Bus(bench::bus::BusBenchArgs),
    /// The echo process of `bench bus`'s baseline (started by it).
    #[command(hide = true)]
    Pong(bench::bus::PongArgs),
}

/// Run `task` to its end on a new async runtime (the cell's tools, the
/// recorder and the cell's benchmarks).
fn block_on<T>(task: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    tokio::runtime::Runtime::new()
        .context("starting the async runtime")?
        .block_on(task)
}

/// Run the parsed command line.
///
/// # Errors
/// Bad scenario files, failed runs and unwritable outputs.
pub fn execute(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Run(args) => experiments::run::run(&args),
        Command::Bench(BenchCommand::Convergence(args)) => bench::convergence::convergence(&args),
        Command::Bench(BenchCommand::Timing(args)) => bench::timing::timing(&args),
        Command::Bench(BenchCommand::Variants(args)) => bench::variants::variants(&args),
        Command::Bench(BenchCommand::Bus(args)) => {
            block_on(bench::bus::bench_bus(&args)).map(|()| ExitCode::SUCCESS)
        }
        Command::Bench(BenchCommand::Estop(args)) => block_on(bench::estop::estop_bench(&args)),
        Command::Bench(BenchCommand::Pong(args)) => {
            block_on(bench::bus::pong(&args)).map(|()| ExitCode::SUCCESS)
        }
        Command::Goals(GoalsCommand::Record(args)) => {
            block_on(cell::goals::record(&args)).map(|()| ExitCode::SUCCESS)
        }
        Command::Launch(args) => block_on(cell::launch::launch(&args)),
        Command::Calibrate(command) => block_on(crate::calibrate::execute(&command)),
        Command::Spy(args) => block_on(cell::spy::spy(&args)).map(|()| ExitCode::SUCCESS),
        Command::Status(args) => block_on(cell::status::status(&args)).map(|()| ExitCode::SUCCESS),
        Command::EStop(args) => block_on(cell::estop::estop(&args)),
        Command::FaultReset(args) => block_on(cell::fault_reset::fault_reset(&args)),
        Command::Record(args) => {
            block_on(recording::record::record(&args)).map(|()| ExitCode::SUCCESS)
        }
        Command::Inspect(args) => recording::inspect::execute(&args),
        Command::Report(args) => experiments::report::execute(&args),
        Command::Replay(args) => {
            block_on(recording::replay::replay(&args)).map(|()| ExitCode::SUCCESS)
        }
        #[cfg(feature = "view")]
        Command::View(args) => block_on(crate::view::view(&args)).map(|()| ExitCode::SUCCESS),
        #[cfg(not(feature = "view"))]
        Command::View(_) => anyhow::bail!(
            "this bgbg was built without the viewer: build it with \
             `cargo build -p deploy --features view --locked` (Rust 1.95; docs/view.md)"
        ),
    }
}
