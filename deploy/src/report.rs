//! Files a run leaves behind: `trajectory.csv`, loss plots (PNG) and the
//! benchmark summaries (JSON).

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;
use serde::Serialize;
use world_state::{goal_loss, pose_feature, ArmId, ComponentId, Scenario};

use crate::episode::{Episode, CONVERGENCE_THRESHOLD};

/// Font for plot text (DejaVu Sans, see `assets/fonts/DejaVu-LICENSE`).
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Why a report could not be written.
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

pub(crate) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in; failure would be a build defect, and the
        // plot then falls back to drawing without text registration.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Draw normalised loss curves, one line per run, with the paper's 0.05
/// convergence threshold dashed.
///
/// # Errors
/// [`ReportError::Plot`] when drawing or encoding fails.
pub fn plot_loss_curves(path: &Path, title: &str, curves: &[Vec<f64>]) -> Result<(), ReportError> {
    register_font();
    let name = path.display().to_string();
    let fail = |e: &dyn std::fmt::Display| ReportError::Plot {
        path: name.clone(),
        message: e.to_string(),
    };
    let steps = curves.iter().map(Vec::len).max().unwrap_or(1).max(2);
    let root = BitMapBackend::new(path, (960, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    #[allow(clippy::cast_precision_loss)]
    let x_max = (steps - 1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 26))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, 0.0..1.05)
        .map_err(|e| fail(&e))?;
    chart
        .configure_mesh()
        .x_desc("planner step")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("normalised goal loss")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(|e| fail(&e))?;
    let alpha = if curves.len() > 20 { 0.35 } else { 0.9 };
    for (i, curve) in curves.iter().enumerate() {
        let color = Palette99::pick(i).mix(alpha);
        // A run that finished early stays at its final loss to the end.
        let last = curve.last().copied().unwrap_or(0.0);
        #[allow(clippy::cast_precision_loss)]
        let points = (0..steps).map(|x| (x as f64, curve.get(x).copied().unwrap_or(last)));
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(|e| fail(&e))?;
    }
    chart
        .draw_series(DashedLineSeries::new(
            [(0.0, CONVERGENCE_THRESHOLD), (x_max, CONVERGENCE_THRESHOLD)],
            8,
            6,
            BLACK.stroke_width(1),
        ))
        .map_err(|e| fail(&e))?
        .label(format!("threshold {CONVERGENCE_THRESHOLD}"))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 16))
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))?;
    Ok(())
}

/// Per-arm counts of one run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ArmSummary {
    /// Arm name.
    pub arm: String,
    /// Components this arm released at their goal.
    pub placed: usize,
    /// Components this arm left for another arm (released short of the goal).
    pub handed_over: usize,
}

/// Per-arm placements and handovers of an episode, from its releases.
#[must_use]
pub fn arm_summaries(scenario: &Scenario, episode: &Episode) -> Vec<ArmSummary> {
    let eps_g = scenario.planner.goal_threshold;
    let mut out: Vec<ArmSummary> = scenario
        .arms
        .iter()
        .map(|a| ArmSummary {
            arm: a.name.clone(),
            placed: 0,
            handed_over: 0,
        })
        .collect();
    for pair in episode.records.windows(2) {
        let (before, after) = (&pair[0], &pair[1]);
        for (c, (held_before, held_after)) in before.held_by.iter().zip(&after.held_by).enumerate()
        {
            let Some(arm) = held_before else { continue };
            if held_after.is_some() {
                continue;
            }
            let spec = &scenario.components[c];
            let g = goal_loss(&pose_feature(&after.poses[c]), &spec.goal_feature());
            if let Some(summary) = out.get_mut(usize::from(arm.0)) {
                if g <= eps_g {
                    summary.placed += 1;
                } else {
                    summary.handed_over += 1;
                }
            }
        }
    }
    out
}

/// The arms that held each component at some point of the episode.
#[must_use]
pub fn holders(episode: &Episode) -> Vec<Vec<ArmId>> {
    let n = episode.components;
    let mut out = vec![Vec::new(); n];
    for row in &episode.records {
        for (c, held) in row.held_by.iter().enumerate() {
            if let Some(arm) = held {
                if !out[c].contains(arm) {
                    out[c].push(*arm);
                }
            }
        }
    }
    out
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
