//! The files a run leaves behind, and their reading: `trajectory.csv`,
//! [`PLACEMENT_CSV`] (one row per component and run: its signed final
//! error in the table frame, written by `bgbg run`, `bgbg bench convergence`
//! and `bgbg launch`), the in-process runs' [`LOSS_CSV`] (the normalised loss
//! per step) and [`TIMING_CSV`] (planner time per component), and the
//! benchmark summaries (JSON).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use world_state::{ComponentId, Scenario};

use crate::experiments::assembly::Episode;
use crate::experiments::placement_error::PlacementRow;

/// Per component and run: the final placement error.
pub const PLACEMENT_CSV: &str = "placement.csv";
/// Per run and step: the normalised goal loss.
pub const LOSS_CSV: &str = "loss.csv";
/// Per run: planner time per component.
pub const TIMING_CSV: &str = "timing.csv";

/// Why a run's files, a figure or a report could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// `bgbg report` found none of the run files in any directory it was given.
    #[error("no placement.csv, loss.csv or timing.csv in any of {dirs}")]
    NoRunFiles {
        /// The directories, comma-separated.
        dirs: String,
    },
    /// File system.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// CSV encoding.
    #[error("cannot write {path}: {source}")]
    Csv {
        /// The file.
        path: String,
        /// The error.
        source: csv::Error,
    },
    /// Plot rendering.
    #[error("cannot draw {path}: {message}")]
    Plot {
        /// The file.
        path: String,
        /// The error.
        message: String,
    },
}

fn component_name(scenario: &Scenario, id: Option<ComponentId>) -> &str {
    id.and_then(|c| scenario.components.get(usize::from(c.0)))
        .map_or("", |c| c.name.as_str())
}

/// Write `trajectory.csv`: per step the total and normalised loss, the
/// number of placed components, and for each arm its sub-goal, phase,
/// gripper state, held component and published energy.
///
/// # Errors
/// [`ReportError`] on I/O failure.
pub fn write_trajectory_csv(
    path: &Path,
    scenario: &Scenario,
    episode: &Episode,
) -> Result<(), ReportError> {
    let name = path.display().to_string();
    let csv_err = |source| ReportError::Csv {
        path: name.clone(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    let mut header = vec![
        "step".to_owned(),
        "total_loss".to_owned(),
        "normalised_loss".to_owned(),
        "placed".to_owned(),
    ];
    for arm in &scenario.arms {
        for col in ["subgoal", "phase", "gripper", "holding", "energy"] {
            header.push(format!("{}_{col}", arm.name));
        }
    }
    w.write_record(&header).map_err(csv_err)?;
    let curve = episode.normalised_curve();
    for (row, normalised) in episode.records.iter().zip(curve) {
        let mut fields = vec![
            row.step.to_string(),
            format!("{:.6e}", row.total_loss),
            format!("{normalised:.6}"),
            row.placed.to_string(),
        ];
        for arm in &row.arms {
            fields.push(component_name(scenario, arm.sub_goal).to_owned());
            fields.push(arm.phase.as_str().to_owned());
            fields.push(if arm.gripper_closed { "closed" } else { "open" }.to_owned());
            fields.push(component_name(scenario, arm.holding).to_owned());
            fields.push(format!("{:.6e}", arm.energy));
        }
        w.write_record(&fields).map_err(csv_err)?;
    }
    w.flush()
        .map_err(|source| ReportError::Io { path: name, source })?;
    Ok(())
}

/// One run's loss curve, one row per step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LossRow {
    /// The run.
    pub run: String,
    /// Planner step.
    pub step: u32,
    /// `Σ g / max Σ g` of the run.
    pub normalised_loss: f64,
}

/// One run's planning time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimingRow {
    /// The run.
    pub run: String,
    /// Time inside planner ticks of all arms over the run, per component, µs.
    pub planner_us_per_component: f64,
}

/// Write the run files of in-process runs into `dir`: [`PLACEMENT_CSV`]
/// (from each run's final poses, ground truth), [`LOSS_CSV`] and
/// [`TIMING_CSV`]. Runs are named by their seed.
///
/// # Errors
/// A file cannot be written.
pub fn write_run_files(
    dir: &Path,
    scenario: &Scenario,
    episodes: &[Episode],
) -> Result<(), ReportError> {
    let eps_g = scenario.planner.goal_threshold;
    let mut placement = Vec::new();
    let mut loss = Vec::new();
    let mut timing = Vec::new();
    for e in episodes {
        let run = e.seed.to_string();
        if let Some(last) = e.records.last() {
            for (spec, pose) in scenario.components.iter().zip(&last.poses) {
                placement.push(PlacementRow::new(&run, &spec.name, pose, &spec.goal, eps_g));
            }
        }
        for (r, l) in e.records.iter().zip(e.normalised_curve()) {
            loss.push(LossRow {
                run: run.clone(),
                step: r.step,
                normalised_loss: l,
            });
        }
        #[allow(clippy::cast_precision_loss)]
        timing.push(TimingRow {
            run,
            planner_us_per_component: e.planner_time.as_secs_f64() * 1e6
                / e.components.max(1) as f64,
        });
    }
    write_rows(&dir.join(PLACEMENT_CSV), &placement)?;
    write_rows(&dir.join(LOSS_CSV), &loss)?;
    write_rows(&dir.join(TIMING_CSV), &timing)
}

/// Write rows as CSV with a header.
///
/// # Errors
/// [`ReportError::Csv`].
pub fn write_rows<T: Serialize>(path: &Path, rows: &[T]) -> Result<(), ReportError> {
    let csv_err = |source| ReportError::Csv {
        path: path.display().to_string(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    for r in rows {
        w.serialize(r).map_err(csv_err)?;
    }
    w.flush().map_err(|source| ReportError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Read rows written by [`write_rows`]; `Ok(None)` when the file is not there.
///
/// # Errors
/// [`ReportError::Csv`] for a file that is there but does not parse (the
/// row and field say where).
pub fn read_rows<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Option<Vec<T>>, ReportError> {
    if !path.exists() {
        return Ok(None);
    }
    let csv_err = |source| ReportError::Csv {
        path: path.display().to_string(),
        source,
    };
    let mut r = csv::Reader::from_path(path).map_err(csv_err)?;
    let rows = r
        .deserialize()
        .collect::<Result<Vec<T>, _>>()
        .map_err(csv_err)?;
    Ok(Some(rows))
}

/// What `bgbg report` read from its run directories.
#[derive(Debug, Clone, Default)]
pub struct Runs {
    /// Every placement row, runs prefixed by their directory.
    pub placement: Vec<PlacementRow>,
    /// Every loss row.
    pub loss: Vec<LossRow>,
    /// Every timing row.
    pub timing: Vec<TimingRow>,
    /// Directories that held none of the files.
    pub empty: Vec<PathBuf>,
}

/// Read the files of every run directory; runs are named
/// `<directory>/<run>` so that seeds of different directories stay apart.
///
/// # Errors
/// A file that is there but does not parse.
pub fn read_runs(dirs: &[PathBuf]) -> Result<Runs, ReportError> {
    let mut out = Runs::default();
    for dir in dirs {
        let tag = |run: &str| format!("{}/{run}", dir.display());
        let placement: Option<Vec<PlacementRow>> = read_rows(&dir.join(PLACEMENT_CSV))?;
        let loss: Option<Vec<LossRow>> = read_rows(&dir.join(LOSS_CSV))?;
        let timing: Option<Vec<TimingRow>> = read_rows(&dir.join(TIMING_CSV))?;
        if placement.is_none() && loss.is_none() && timing.is_none() {
            out.empty.push(dir.clone());
        }
        out.placement
            .extend(placement.into_iter().flatten().map(|mut r| {
                r.run = tag(&r.run);
                r
            }));
        out.loss.extend(loss.into_iter().flatten().map(|mut r| {
            r.run = tag(&r.run);
            r
        }));
        out.timing.extend(timing.into_iter().flatten().map(|mut r| {
            r.run = tag(&r.run);
            r
        }));
    }
    Ok(out)
}

/// Create a directory and its parents.
///
/// # Errors
/// [`ReportError::Io`].
pub fn ensure_dir(dir: &Path) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        path: dir.display().to_string(),
        source,
    })
}

/// Write a value as pretty JSON.
///
/// # Errors
/// [`ReportError::Io`].
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), ReportError> {
    let io = |source| ReportError::Io {
        path: path.display().to_string(),
        source,
    };
    let text = serde_json::to_string_pretty(value).map_err(|e| io(std::io::Error::other(e)))?;
    std::fs::write(path, text + "\n").map_err(io)
}
