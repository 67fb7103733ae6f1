//! `bgbg bench variants`: assembly over a family of scenario variants (a
//! directory of scenario files), one summary line each.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;

use super::convergence::{convergence_summary, AUTHORS_BUDGET};
use super::timing::timing_summary;
use super::{progress, run_many, Workers};
use crate::experiments::assembly::arm_summaries;
use crate::experiments::run_files::{ensure_dir, write_json};
use crate::experiments::{load_with, PhysicsArgs};

/// Options of `bgbg bench variants`.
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
    #[arg(long, default_value_t = AUTHORS_BUDGET, value_parser = clap::value_parser!(u32).range(1..))]
    pub budget: u32,
    /// Output directory: one `<variant>.json` summary each and `variants.json`.
    #[arg(long, default_value = "runs/variants")]
    pub out: PathBuf,
    /// The threads.
    #[command(flatten)]
    pub workers: Workers,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// Run `bgbg bench variants`: every scenario of the directory, one summary
/// line and one `<variant>.json` each, and `variants.json`.
///
/// # Errors
/// An unreadable or empty directory, a bad scenario file, a failed run or an
/// unwritable output.
pub fn variants(args: &VariantsArgs) -> Result<ExitCode> {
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
        let episodes = run_many(&scenario, args.seed, runs, args.workers.count(), &|| {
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
