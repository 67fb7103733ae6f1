//! `bgbg bench timing`: the paper's "Task And Motion Planning Speed
//! Comparison", planning time per component and per tick, measured on one
//! thread.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;

use super::{progress, run_many, ScenarioRuns, Spread};
use crate::experiments::assembly::Episode;
use crate::experiments::load;

/// Options of `bgbg bench timing`.
#[derive(Debug, Args)]
pub struct TimingArgs {
    /// The scenario and its seeds.
    #[command(flatten)]
    pub runs: ScenarioRuns,
}

/// Figures of `bgbg bench timing`.
#[derive(Debug, Clone, Serialize)]
pub struct TimingSummary {
    /// Runs.
    pub runs: usize,
    /// Components per assembly.
    pub components: usize,
    /// Runs that assembled completely.
    pub assembled: usize,
    /// Planner time per component over one whole assembly, µs.
    pub per_component_us: Spread,
    /// One planner tick (one hand), ns.
    pub per_tick_ns: Spread,
    /// Planner ticks per assembly (all hands).
    pub ticks_per_run: Spread,
    /// Simulator time per assembly (excluded from the planner figures), ms.
    pub sim_per_run_ms: Spread,
}

fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

/// Summarise timing runs. Per component: the time spent in planner ticks
/// of all arms over one unpaced assembly divided by its component count.
#[must_use]
pub fn timing_summary(episodes: &[Episode]) -> Option<TimingSummary> {
    #[allow(clippy::cast_precision_loss)]
    let per_component: Vec<f64> = episodes
        .iter()
        .map(|e| us(e.planner_time) / e.components.max(1) as f64)
        .collect();
    let ticks: Vec<f64> = episodes
        .iter()
        .flat_map(|e| e.tick_times.iter().map(|d| d.as_secs_f64() * 1e9))
        .collect();
    #[allow(clippy::cast_precision_loss)]
    let ticks_per_run: Vec<f64> = episodes.iter().map(|e| e.tick_times.len() as f64).collect();
    let sim: Vec<f64> = episodes
        .iter()
        .map(|e| e.sim_time.as_secs_f64() * 1e3)
        .collect();
    Some(TimingSummary {
        runs: episodes.len(),
        components: episodes.first()?.components,
        assembled: episodes.iter().filter(|e| e.assembled).count(),
        per_component_us: Spread::of(&per_component)?,
        per_tick_ns: Spread::of(&ticks)?,
        ticks_per_run: Spread::of(&ticks_per_run)?,
        sim_per_run_ms: Spread::of(&sim)?,
    })
}

/// Run `bgbg bench timing` on one thread and print the figures, ending
/// with the planner time per component.
///
/// # Errors
/// A bad scenario file or a failed run.
pub fn timing(args: &TimingArgs) -> Result<ExitCode> {
    let ScenarioRuns {
        scenario: ref path,
        runs,
        seed,
    } = args.runs;
    let scenario = load(path)?;
    let bar = progress(u64::from(runs));
    let runs = runs as usize;
    // One thread: the figures are per-core compute time, undisturbed.
    let episodes = run_many(&scenario, seed, runs, 1, &|| bar.inc(1))?;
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
