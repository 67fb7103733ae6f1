//! `bgbg run`: one simulated assembly in one process (all arms, the agents'
//! planner): `trajectory.csv`, the run files `bgbg report` reads, a loss
//! plot and a summary of the run.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;

use crate::experiments::assembly::{
    arm_summaries, holders, run_episode, RunOptions, CONVERGENCE_THRESHOLD,
};
use crate::experiments::figures::plot_loss_curves;
use crate::experiments::run_files::{ensure_dir, write_run_files, write_trajectory_csv};
use crate::experiments::{load_with, PhysicsArgs};

/// Exit status of `bgbg run` when the run finished but the assembly did not
/// complete.
pub const EXIT_NOT_ASSEMBLED: u8 = 3;

/// Options of `bgbg run`.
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

/// Run `bgbg run`: one assembly, its files, and a summary of it; exit
/// [`EXIT_NOT_ASSEMBLED`] when the assembly did not complete.
///
/// # Errors
/// A bad scenario file, a failed run or an unwritable output.
pub fn run(args: &RunArgs) -> Result<ExitCode> {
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
