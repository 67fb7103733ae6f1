//! `bgbg bench convergence`: the paper's "Convergence" experiment, many runs
//! from random initial states, judged by the paper's criterion (normalised
//! goal loss below 0.05) beside the headline, assembled (every component
//! placed and released).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use serde::Serialize;
use world_state::{normalised_loss, Scenario};

use super::{progress, quantile, run_many, ScenarioRuns, Workers};
use crate::experiments::assembly::{Episode, CONVERGENCE_THRESHOLD};
use crate::experiments::figures::plot_loss_curves;
use crate::experiments::run_files::{ensure_dir, write_json, write_run_files};
use crate::experiments::{load_with, PhysicsArgs};

/// Options of `bgbg bench convergence`.
#[derive(Debug, Args)]
pub struct ConvergenceArgs {
    /// The scenario and its seeds.
    #[command(flatten)]
    pub runs: ScenarioRuns,
    /// Output directory for summary.json and loss_curves.png.
    #[arg(long, default_value = "runs/convergence")]
    pub out: PathBuf,
    /// The threads.
    #[command(flatten)]
    pub workers: Workers,
    /// Step budget of the `within_budget` counts (the authors' setting: 180).
    #[arg(long, default_value_t = AUTHORS_BUDGET, value_parser = clap::value_parser!(u32).range(1..))]
    pub budget: u32,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// The step budget of the authors' setting: their planner runs 180 steps of
/// step size 0.2 (from the authors' code and logs).
pub const AUTHORS_BUDGET: u32 = 180;

/// One run in `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Seed of the initial poses.
    pub seed: u64,
    /// Normalised loss at the end (this run's own maximum as normaliser).
    pub final_loss: f64,
    /// Final loss normalised by the experiment's one constant
    /// ([`ConvergenceSummary::common_normaliser`]).
    pub final_loss_common: f64,
    /// First step with normalised loss below the threshold, if any.
    pub steps_to_converge: Option<u32>,
    /// First step with every component placed and none held, if any.
    pub steps_to_assemble: Option<u32>,
    /// Steps simulated.
    pub steps: u32,
    /// Every component placed and released at the end.
    pub assembled: bool,
    /// Assembled within the step budget.
    pub assembled_within_budget: bool,
    /// Grasps granted on a part another hand held (must be 0).
    pub contested_grasps: u32,
}

/// Runs meeting each criterion, out of [`ConvergenceSummary::runs`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Counts {
    /// Every component within `ε_g` of its goal, none held: the headline.
    pub assembled: usize,
    /// The paper's criterion, each run normalised by its own maximum.
    pub converged: usize,
    /// The paper's criterion, every run normalised by one constant.
    pub converged_common: usize,
}

/// `summary.json` of `bgbg bench convergence`.
#[derive(Debug, Clone, Serialize)]
pub struct ConvergenceSummary {
    /// Scenario name.
    pub scenario: String,
    /// Number of runs.
    pub runs: usize,
    /// Runs with every component placed and none held at the end: the
    /// headline.
    pub assembled: usize,
    /// Runs whose final normalised loss (own maximum) is below the threshold.
    pub converged: usize,
    /// Runs whose final loss over [`Self::common_normaliser`] is below the
    /// threshold.
    pub converged_common: usize,
    /// The one normaliser for all runs: the largest `Σ_n g_n` of any run.
    pub common_normaliser: f64,
    /// The step budget of the `within_budget` counts.
    pub budget_steps: u32,
    /// The counts after `budget_steps` steps (the authors' setting).
    pub within_budget: Counts,
    /// Grasps granted on a part another hand held, over all runs (must be 0).
    pub contested_grasps: u64,
    /// The convergence threshold on the normalised loss (paper: 0.05).
    pub threshold: f64,
    /// First seed.
    pub seed: u64,
    /// Median steps to converge over converged runs.
    pub steps_to_converge_median: Option<f64>,
    /// Largest steps to converge over converged runs.
    pub steps_to_converge_max: Option<u32>,
    /// Median steps to assemble over assembled runs.
    pub steps_to_assemble_median: Option<f64>,
    /// Largest steps to assemble over assembled runs.
    pub steps_to_assemble_max: Option<u32>,
    /// One entry per run, in seed order.
    pub per_run: Vec<RunSummary>,
}

/// Summarise convergence runs.
#[must_use]
pub fn convergence_summary(
    scenario: &Scenario,
    seed: u64,
    budget: u32,
    episodes: &[Episode],
) -> ConvergenceSummary {
    let common = episodes
        .iter()
        .map(|e| e.max_total_loss)
        .fold(0.0, f64::max);
    let per_run: Vec<RunSummary> = episodes
        .iter()
        .map(|e| {
            let steps_to_assemble = e.steps_to_assemble();
            RunSummary {
                seed: e.seed,
                final_loss: e.final_loss(),
                final_loss_common: normalised_loss(e.total_loss_at(u32::MAX), common),
                steps_to_converge: e.steps_to_converge(),
                steps_to_assemble,
                steps: e.records.last().map_or(0, |r| r.step),
                assembled: e.assembled,
                assembled_within_budget: steps_to_assemble.is_some_and(|s| s <= budget),
                contested_grasps: e.contested_grasps,
            }
        })
        .collect();
    let count = |f: &dyn Fn(&Episode) -> bool| episodes.iter().filter(|e| f(e)).count();
    let at_budget = |e: &Episode, norm: f64| {
        normalised_loss(e.total_loss_at(budget), norm) < CONVERGENCE_THRESHOLD
    };
    let within_budget = Counts {
        assembled: per_run.iter().filter(|r| r.assembled_within_budget).count(),
        converged: count(&|e| at_budget(e, e.max_total_loss)),
        converged_common: count(&|e| at_budget(e, common)),
    };
    let mut steps: Vec<f64> = per_run
        .iter()
        .filter(|r| r.final_loss < CONVERGENCE_THRESHOLD)
        .filter_map(|r| r.steps_to_converge.map(f64::from))
        .collect();
    steps.sort_by(f64::total_cmp);
    let mut assemble: Vec<f64> = per_run
        .iter()
        .filter(|r| r.assembled)
        .filter_map(|r| r.steps_to_assemble.map(f64::from))
        .collect();
    assemble.sort_by(f64::total_cmp);
    ConvergenceSummary {
        scenario: scenario.name.clone(),
        runs: episodes.len(),
        assembled: count(&|e| e.assembled),
        converged: count(&Episode::converged),
        converged_common: per_run
            .iter()
            .filter(|r| r.final_loss_common < CONVERGENCE_THRESHOLD)
            .count(),
        common_normaliser: common,
        budget_steps: budget,
        within_budget,
        contested_grasps: episodes.iter().map(|e| u64::from(e.contested_grasps)).sum(),
        threshold: CONVERGENCE_THRESHOLD,
        seed,
        steps_to_converge_median: quantile(&steps, 0.5),
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        steps_to_converge_max: steps.last().map(|s| *s as u32),
        steps_to_assemble_median: quantile(&assemble, 0.5),
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        steps_to_assemble_max: assemble.last().map(|s| *s as u32),
        per_run,
    }
}

/// Run `bgbg bench convergence`: the runs, `summary.json`, the run files
/// and the loss curves; a summary ending with the assembled count.
///
/// # Errors
/// A bad scenario file, a failed run or an unwritable output.
pub fn convergence(args: &ConvergenceArgs) -> Result<ExitCode> {
    let ScenarioRuns {
        scenario: ref path,
        runs,
        seed,
    } = args.runs;
    let scenario = load_with(path, args.physics)?;
    let bar = progress(u64::from(runs));
    let runs = runs as usize;
    let episodes = run_many(&scenario, seed, runs, args.workers.count(), &|| bar.inc(1))?;
    bar.finish_and_clear();
    ensure_dir(&args.out)?;
    let summary = convergence_summary(&scenario, seed, args.budget, &episodes);
    write_json(&args.out.join("summary.json"), &summary)?;
    write_run_files(&args.out, &scenario, &episodes)?;
    let curves: Vec<Vec<f64>> = episodes.iter().map(Episode::normalised_curve).collect();
    plot_loss_curves(
        &args.out.join("loss_curves.png"),
        &format!("{}: {} runs from seed {}", scenario.name, runs, seed),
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
