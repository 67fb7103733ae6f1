//! The `bgbg` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use world_state::Scenario;

use crate::bench::{convergence_summary, run_many, timing_summary};
use crate::episode::{run_episode, RunOptions, CONVERGENCE_THRESHOLD};
use crate::evaluation::write_run_files;
use crate::report::{
    arm_summaries, ensure_dir, holders, plot_loss_curves, write_json, write_trajectory_csv,
};

/// Exit status of `bgbg run` when the run finished but the assembly did not
/// complete.
pub const EXIT_NOT_ASSEMBLED: u8 = 3;

/// BGBG: decentralised gradient-based planning for bimanual assembly. Simulated runs and the
/// paper's benchmarks in one process; a multi-process cell (`launch`) and the tools of a running
/// cell: `status`, `spy`, `record`, the latched e-stop (`estop`, `estop --reset`) and an arm's
/// `fault-reset`.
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
    /// One simulated assembly in one process (all arms, the agents' planner).
    Run(RunArgs),
    /// The paper's experiments.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Start a whole simulated cell, one process per role and arm, and supervise it.
    Launch(crate::launch::LaunchArgs),
    /// Print decoded samples of a running cell.
    Spy(crate::spy::SpyArgs),
    /// Print every process's JSON status (with the e-stop each latch holder has, `estop`).
    Status(crate::spy::StatusArgs),
    /// Engage the running cell's latched e-stop, or release it with `--reset`, and confirm that
    /// every latch holder has it (`docs/deploy.md`).
    #[command(name = "estop")]
    EStop(crate::estop::EStopArgs),
    /// Ask an arm's bridge to reset its controller's fault (`docs/deploy.md`).
    FaultReset(crate::fault_reset::FaultResetArgs),
    /// Record a cell's bus to an MCAP file until SIGINT or SIGTERM (`docs/recording.md`).
    Record(crate::record::RecordArgs),
    /// What an MCAP recording holds: counts per key, time spans, gaps, decode errors.
    Inspect(InspectArgs),
    /// Publish a recording's messages again at their recorded pace (`docs/recording.md`).
    Replay(crate::replay::ReplayArgs),
    /// Show a cell, live or from a recording, in Rerun's 3D viewer, or save it as an `.rrd` file
    /// (`docs/view.md`; needs `cargo build -p deploy --features view`).
    #[cfg(feature = "view")]
    View(crate::view::ViewArgs),
    /// Show a cell in Rerun: this `bgbg` was built without the `view` feature.
    #[cfg(not(feature = "view"))]
    View(ViewUnavailable),
    /// The paper's evaluation from run directories: Table I, the error violins, the loss
    /// staircase and the planning-time boxes (`docs/report.md`).
    Report(ReportArgs),
    /// Goal sets: record the current component poses as goals.
    #[command(subcommand)]
    Goals(GoalsCommand),
}

/// `bgbg view` in a `bgbg` built without the `view` feature: any arguments,
/// and an error that says how to build it.
#[cfg(not(feature = "view"))]
#[derive(Debug, Clone, Args)]
pub struct ViewUnavailable {
    /// `bgbg view`'s options (`docs/view.md`).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<String>,
}

/// Options of `bgbg report`.
#[derive(Debug, Clone, Args)]
pub struct ReportArgs {
    /// Run directories (of `bgbg run`, `bgbg bench convergence`, `bgbg launch`).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Where to write `report.md`, `table1.json` and the figures.
    #[arg(long, default_value = "runs/report")]
    pub out: PathBuf,
}

/// Options of `bgbg inspect`.
#[derive(Debug, Clone, Args)]
pub struct InspectArgs {
    /// The MCAP file.
    pub file: PathBuf,
    /// JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `bgbg goals ...`.
#[derive(Debug, Subcommand)]
pub enum GoalsCommand {
    /// Store the current component poses of a running cell as a goal set.
    Record(crate::goals::RecordArgs),
}

/// Simulator physics beyond the scenario file's (`docs/scenarios.md`,
/// `[sim]`): switches that only turn a setting on.
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct PhysicsArgs {
    /// Quasi-static gravity (`sim.gravity`): released parts settle onto what
    /// is under them. Refused for a scenario whose goals float.
    #[arg(long)]
    pub gravity: bool,
    /// The gripper body is a collider (`sim.hand_collider`).
    #[arg(long)]
    pub hand_collider: bool,
}

/// `bgbg run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Scenario file (TOML).
    #[arg(long, default_value = "scenarios/square.toml")]
    pub scenario: PathBuf,
    /// Seed of the random initial poses.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory for trajectory.csv and loss.png.
    #[arg(long, default_value = "runs/latest")]
    pub out: PathBuf,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// `bgbg bench ...`.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Convergence over many random initial states (paper: 50 runs).
    Convergence(ConvergenceArgs),
    /// Planning time per component and per tick.
    Timing(TimingArgs),
    /// Assembly over a family of scenario variants (a directory of scenario
    /// files), one summary line each.
    Variants(VariantsArgs),
    /// How fast the e-stop stops a running cell: from `bgbg estop` to each
    /// bridge's last moving command (`docs/kinova.md`).
    Estop(crate::estop_bench::EstopBenchArgs),
    /// Replanning latency across processes beside the bus's own latency.
    Bus(crate::busbench::BusBenchArgs),
    /// The echo process of `bench bus`'s baseline (started by it).
    #[command(hide = true)]
    Pong(crate::busbench::PongArgs),
}

/// `bgbg bench convergence`.
#[derive(Debug, Args)]
pub struct ConvergenceArgs {
    /// Scenario file (TOML).
    #[arg(long, default_value = "scenarios/square.toml")]
    pub scenario: PathBuf,
    /// Number of runs (seeds S..S+N-1).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub runs: u32,
    /// First seed S.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory for summary.json and loss_curves.png.
    #[arg(long, default_value = "runs/convergence")]
    pub out: PathBuf,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Step budget of the `within_budget` counts (the authors' setting: 180).
    #[arg(long, default_value_t = crate::bench::AUTHORS_BUDGET, value_parser = clap::value_parser!(u32).range(1..))]
    pub budget: u32,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// `bgbg bench variants`.
#[derive(Debug, Args)]
pub struct VariantsArgs {
    /// Directory of scenario files (every `*.toml`, in name order).
    #[arg(long, default_value = "scenarios/variants")]
    pub dir: PathBuf,
    /// Runs per variant (seeds S..S+N-1).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub runs: u32,
    /// First seed S.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Step budget of the `within_budget` counts.
    #[arg(long, default_value_t = crate::bench::AUTHORS_BUDGET, value_parser = clap::value_parser!(u32).range(1..))]
    pub budget: u32,
    /// Output directory: one `<variant>.json` summary each and `variants.json`.
    #[arg(long, default_value = "runs/variants")]
    pub out: PathBuf,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// `bgbg bench timing`.
#[derive(Debug, Args)]
pub struct TimingArgs {
    /// Scenario file (TOML).
    #[arg(long, default_value = "scenarios/square.toml")]
    pub scenario: PathBuf,
    /// Number of runs (seeds S..S+N-1).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub runs: u32,
    /// First seed S.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

fn load(path: &Path) -> Result<Scenario> {
    Scenario::load(path).map_err(anyhow::Error::new)
}

fn load_with(path: &Path, physics: PhysicsArgs) -> Result<Scenario> {
    load(path)?
        .with_table_physics(physics.gravity, physics.hand_collider)
        .map_err(anyhow::Error::new)
}

/// Run the parsed command line.
///
/// # Errors
/// Bad scenario files, failed runs and unwritable outputs.
pub fn execute(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Run(args) => run(&args),
        Command::Bench(BenchCommand::Convergence(args)) => convergence(&args),
        Command::Bench(BenchCommand::Timing(args)) => timing(&args),
        Command::Bench(BenchCommand::Variants(args)) => variants(&args),
        Command::Bench(BenchCommand::Bus(args)) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::busbench::bench_bus(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(BenchCommand::Estop(args)) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::estop_bench::estop_bench(&args))
        }
        Command::Bench(BenchCommand::Pong(args)) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::busbench::pong(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Goals(GoalsCommand::Record(args)) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::goals::record(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Launch(args) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::launch::launch(&args))
        }
        Command::Spy(args) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::spy::spy(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Status(args) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::spy::status(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::EStop(args) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::estop::estop(&args))
        }
        Command::FaultReset(args) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::fault_reset::fault_reset(&args))
        }
        Command::Record(args) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::record::record(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Inspect(args) => {
            out!("{}", crate::record::inspect_file(&args.file, args.json)?);
            Ok(ExitCode::SUCCESS)
        }
        Command::Report(args) => {
            let r = crate::evaluation::report(&args.dirs, &args.out)?;
            out!("{}", r.table.markdown().trim_end());
            out!(
                "{} placed of {} components in {} runs; wrote {}",
                r.table.placed,
                r.table.components,
                r.table.runs,
                r.page.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Replay(args) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::replay::replay(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        #[cfg(feature = "view")]
        Command::View(args) => {
            let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
            rt.block_on(crate::view::view(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        #[cfg(not(feature = "view"))]
        Command::View(_) => anyhow::bail!(
            "this bgbg was built without the viewer: build it with \
             `cargo build -p deploy --features view --locked` (Rust 1.95; docs/view.md)"
        ),
    }
}

fn run(args: &RunArgs) -> Result<ExitCode> {
    let scenario = load_with(&args.scenario, args.physics)?;
    let episode = run_episode(&scenario, args.seed, RunOptions::default())
        .with_context(|| format!("run of {} with seed {}", args.scenario.display(), args.seed))?;
    ensure_dir(&args.out)?;
    let csv = args.out.join("trajectory.csv");
    write_trajectory_csv(&csv, &scenario, &episode)?;
    write_run_files(&args.out, &scenario, std::slice::from_ref(&episode))?;
    let png = args.out.join("loss.png");
    plot_loss_curves(
        &png,
        &format!("{}: seed {}", scenario.name, args.seed),
        &[episode.normalised_curve()],
    )?;

    let last = episode.records.last().map_or(0, |r| r.step);
    out!(
        "scenario      {} ({} components, {} arms)",
        scenario.name,
        scenario.components.len(),
        scenario.arms.len()
    );
    out!("seed          {}", args.seed);
    out!("steps         {last} of {}", scenario.steps);
    let placed = episode.records.last().map_or(0, |r| r.placed);
    out!(
        "assembled     {} (placed {placed}/{})",
        if episode.assembled { "yes" } else { "no" },
        scenario.components.len()
    );
    let goals: Vec<_> = scenario.components.iter().map(|c| c.goal).collect();
    if let Some((c, d, yaw)) = episode.farthest_from_goal(&goals) {
        out!(
            "farthest      {} {d:.3} m and {yaw:.1} deg from its goal",
            scenario.components[c].name
        );
    }
    out!(
        "final loss    {:.5} (normalised; converged below {CONVERGENCE_THRESHOLD})",
        episode.final_loss()
    );
    match episode.steps_to_converge() {
        Some(s) => out!("converged at  step {s}"),
        None => out!("converged at  never"),
    }
    for arm in arm_summaries(&scenario, &episode) {
        out!(
            "arm {:<9} placed {} handed over {}",
            arm.arm,
            arm.placed,
            arm.handed_over
        );
    }
    let shared = holders(&episode).iter().filter(|h| h.len() > 1).count();
    out!("shared parts  {shared} (held by more than one arm)");
    #[allow(clippy::cast_precision_loss)]
    let per_component = episode.planner_time.as_secs_f64() * 1e6 / scenario.components.len() as f64;
    out!(
        "planner time  {:.1} us total, {per_component:.1} us per component",
        episode.planner_time.as_secs_f64() * 1e6
    );
    out!("wrote         {} and {}", csv.display(), png.display());
    Ok(if episode.assembled {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_NOT_ASSEMBLED)
    })
}

fn progress(runs: u64) -> ProgressBar {
    let bar = ProgressBar::new(runs);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs {elapsed_precise} eta {eta}")
    {
        bar.set_style(style);
    }
    bar
}

fn threads(requested: Option<usize>) -> usize {
    requested
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, std::num::NonZero::get))
        .max(1)
}

fn convergence(args: &ConvergenceArgs) -> Result<ExitCode> {
    let scenario = load_with(&args.scenario, args.physics)?;
    let runs = args.runs as usize;
    let bar = progress(u64::from(args.runs));
    let episodes = run_many(&scenario, args.seed, runs, threads(args.threads), &|| {
        bar.inc(1)
    })?;
    bar.finish_and_clear();
    ensure_dir(&args.out)?;
    let summary = convergence_summary(&scenario, args.seed, args.budget, &episodes);
    write_json(&args.out.join("summary.json"), &summary)?;
    write_run_files(&args.out, &scenario, &episodes)?;
    let curves: Vec<Vec<f64>> = episodes
        .iter()
        .map(crate::episode::Episode::normalised_curve)
        .collect();
    plot_loss_curves(
        &args.out.join("loss_curves.png"),
        &format!("{}: {} runs from seed {}", scenario.name, runs, args.seed),
        &curves,
    )?;
    let n = summary.runs;
    if let Some(m) = summary.steps_to_assemble_median {
        out!(
            "steps to assemble median={m:.0} max={}",
            summary.steps_to_assemble_max.unwrap_or(0)
        );
    }
    out!(
        "paper's criterion (normalised loss < {}): converged {}/{n} (each run's own maximum), {}/{n} (one normaliser for all runs)",
        summary.threshold, summary.converged, summary.converged_common
    );
    let b = &summary.within_budget;
    out!(
        "within {} steps: assembled {}/{n}, converged {}/{n} (own maximum), {}/{n} (one normaliser)",
        summary.budget_steps, b.assembled, b.converged, b.converged_common
    );
    out!("contested grasps {}", summary.contested_grasps);
    out!("wrote {}", args.out.join("summary.json").display());
    out!("assembled {}/{n}", summary.assembled);
    Ok(ExitCode::SUCCESS)
}

fn variants(args: &VariantsArgs) -> Result<ExitCode> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(&args.dir)
        .with_context(|| format!("reading {}", args.dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    if files.is_empty() {
        anyhow::bail!("no scenario files (*.toml) in {}", args.dir.display());
    }
    ensure_dir(&args.out)?;
    let runs = args.runs as usize;
    let mut rows = Vec::new();
    out!(
        "{:<28} {:>6} {:>9} {:>9} {:>8} {:>10} {:>12} {:>9}",
        "variant",
        "parts",
        "assembled",
        "converged",
        "<=budget",
        "steps med",
        "max placed/n",
        "us/part"
    );
    for file in &files {
        let scenario = load_with(file, args.physics)?;
        let bar = progress(u64::from(args.runs));
        let episodes = run_many(&scenario, args.seed, runs, threads(args.threads), &|| {
            bar.inc(1)
        })?;
        bar.finish_and_clear();
        let summary = convergence_summary(&scenario, args.seed, args.budget, &episodes);
        let n = scenario.components.len();
        // Placements per run: releases of a part at its goal, by any arm.
        let placements: Vec<usize> = episodes
            .iter()
            .map(|e| arm_summaries(&scenario, e).iter().map(|a| a.placed).sum())
            .collect();
        let (worst_seed, worst) = episodes
            .iter()
            .zip(&placements)
            .max_by_key(|(e, p)| (**p, std::cmp::Reverse(e.seed)))
            .map_or((None, 0), |(e, p)| (Some(e.seed), *p));
        #[allow(clippy::cast_precision_loss)]
        let worst_ratio = worst as f64 / n.max(1) as f64;
        // Planner time per component over one assembly (all arms' ticks),
        // median over the runs; measured alongside the other runs' threads.
        let per_part_us = timing_summary(&episodes).map(|t| t.per_component_us.median);
        out!(
            "{:<28} {:>6} {:>9} {:>9} {:>8} {:>10} {:>12.2} {:>9}",
            scenario.name,
            n,
            format!("{}/{runs}", summary.assembled),
            format!("{}/{runs}", summary.converged),
            format!("{}/{runs}", summary.within_budget.assembled),
            summary
                .steps_to_assemble_median
                .map_or("-".to_owned(), |m| format!("{m:.0}")),
            worst_ratio,
            per_part_us.map_or("-".to_owned(), |u| format!("{u:.1}"))
        );
        let failed: Vec<u64> = summary
            .per_run
            .iter()
            .filter(|r| !r.assembled)
            .map(|r| r.seed)
            .collect();
        rows.push(serde_json::json!({
            "variant": scenario.name,
            "file": file.display().to_string(),
            "parts": n,
            "runs": runs,
            "assembled": summary.assembled,
            "converged": summary.converged,
            "assembled_within_budget": summary.within_budget.assembled,
            "steps_to_assemble_median": summary.steps_to_assemble_median,
            "max_placements_per_part": worst_ratio,
            "max_placements_seed": worst_seed,
            "planner_us_per_part_median": per_part_us,
            "contested_grasps": summary.contested_grasps,
            "not_assembled_seeds": failed,
        }));
        write_json(&args.out.join(format!("{}.json", scenario.name)), &summary)?;
    }
    write_json(&args.out.join("variants.json"), &rows)?;
    out!("wrote {}", args.out.join("variants.json").display());
    Ok(ExitCode::SUCCESS)
}

fn timing(args: &TimingArgs) -> Result<ExitCode> {
    let scenario = load(&args.scenario)?;
    let runs = args.runs as usize;
    let bar = progress(u64::from(args.runs));
    // One thread: the figures are per-core compute time, undisturbed.
    let episodes = run_many(&scenario, args.seed, runs, 1, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let t = timing_summary(&episodes).context("no runs")?;
    out!(
        "runs={} components={} assembled={}",
        t.runs,
        t.components,
        t.assembled
    );
    out!(
        "ticks_per_run median={:.0} p90={:.0} max={:.0}",
        t.ticks_per_run.median,
        t.ticks_per_run.p90,
        t.ticks_per_run.max
    );
    out!(
        "per_tick_ns median={:.0} p90={:.0} max={:.0}",
        t.per_tick_ns.median,
        t.per_tick_ns.p90,
        t.per_tick_ns.max
    );
    out!(
        "sim_per_run_ms median={:.2} p90={:.2} max={:.2} (excluded)",
        t.sim_per_run_ms.median,
        t.sim_per_run_ms.p90,
        t.sim_per_run_ms.max
    );
    out!(
        "per_component_us median={:.2} p90={:.2} max={:.2}",
        t.per_component_us.median,
        t.per_component_us.p90,
        t.per_component_us.max
    );
    Ok(ExitCode::SUCCESS)
}
