//! The paper's experiments in one process, over many random initial states:
//! convergence ([`convergence`], the paper's "Convergence"), planning time
//! per component ([`timing`], "Task And Motion Planning Speed Comparison")
//! and assembly over a family of scenario variants ([`variants`]); and two
//! benchmarks of a running cell: replanning latency across processes beside
//! the bus's own ([`bus`]) and how fast the e-stop stops the arms
//! ([`estop`]).

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use world_state::Scenario;

use crate::experiments::assembly::{run_episode, Episode, EpisodeError, RunOptions};

pub mod bus;
pub mod convergence;
pub mod estop;
pub mod timing;
pub mod variants;

/// The runs of a benchmark on one scenario, seeds `S..S+N-1` (`bgbg bench
/// convergence`, `bgbg bench timing`).
#[derive(Debug, Clone, Args)]
pub struct ScenarioRuns {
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

/// How many threads run a benchmark's runs (`bgbg bench convergence`,
/// `bgbg bench variants`).
#[derive(Debug, Clone, Copy, Args)]
pub struct Workers {
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

impl Workers {
    /// The threads to run on: as asked, else one per core; at least one.
    #[must_use]
    pub fn count(self) -> usize {
        self.threads
            .unwrap_or_else(|| {
                std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
            })
            .max(1)
    }
}

/// A progress bar over `runs` runs (on stderr).
fn progress(runs: u64) -> ProgressBar {
    let bar = ProgressBar::new(runs);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs {elapsed_precise} eta {eta}")
    {
        bar.set_style(style);
    }
    bar
}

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
