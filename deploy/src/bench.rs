//! The paper's experiments: convergence over many random initial states
//! ("Convergence") and planning time per component ("Task And Motion
//! Planning Speed Comparison").

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use serde::Serialize;
use world_state::{normalised_loss, Scenario};

use crate::episode::{run_episode, Episode, EpisodeError, RunOptions, CONVERGENCE_THRESHOLD};

/// Run `runs` episodes with seeds `seed..seed+runs` on up to `threads`
/// threads. Results come back in seed order and do not depend on the thread
/// count (each run is independent and deterministic). `on_done` is called
/// once per finished run (for a progress bar).
///
/// # Errors
/// The first [`EpisodeError`] in seed order.
pub fn run_many(
    scenario: &Scenario,
    seed: u64,
    runs: usize,
    threads: usize,
    on_done: &(dyn Fn() + Sync),
) -> Result<Vec<Episode>, EpisodeError> {
    let next = AtomicUsize::new(0);
    let mut results: Vec<(usize, Result<Episode, EpisodeError>)> = Vec::with_capacity(runs);
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads.clamp(1, runs.max(1)))
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= runs {
                            break mine;
                        }
                        mine.push((
                            i,
                            run_episode(scenario, seed + i as u64, RunOptions::default()),
                        ));
                        on_done();
                    }
                })
            })
            .collect();
        for worker in workers {
            match worker.join() {
                Ok(mine) => results.extend(mine),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
    });
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, r)| r).collect()
}

/// The step budget of the authors' setting: their planner runs 180 steps of
/// step size 0.2 (issue #8, from the authors' code and logs).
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

/// Median, p90, p99 and max of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Median.
    pub median: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl Spread {
    /// The spread of `values` (any order); `None` when empty.
    #[must_use]
    pub fn of(values: &[f64]) -> Option<Self> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        Some(Self {
            median: quantile(&v, 0.5)?,
            p90: quantile(&v, 0.9)?,
            p99: quantile(&v, 0.99)?,
            max: *v.last()?,
        })
    }
}

/// Linear-interpolated quantile of sorted values.
#[must_use]
pub fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    #[allow(clippy::cast_precision_loss)]
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    #[allow(clippy::cast_precision_loss)]
    let frac = pos - lo as f64;
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * frac)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.5), Some(2.5));
        assert_eq!(quantile(&v, 1.0), Some(4.0));
        assert_eq!(quantile(&[], 0.5), None);
        let s = Spread::of(&[5.0, 1.0, 3.0]).expect("non-empty");
        assert_eq!((s.median, s.max), (3.0, 5.0));
    }
}
