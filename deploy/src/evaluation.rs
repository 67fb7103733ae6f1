//! The paper's evaluation from run directories (`bgbg report`): Table I
//! (final placement error in X and Y, mm, and yaw, degrees: mean, standard
//! deviation and RMSE over every placed component), the error violins of
//! Fig. 7, the loss staircase of Fig. 4 and the planning-time boxes of
//! Fig. 5. `docs/report.md` describes the files and the page.
//!
//! Every run directory that `bgbg run`, `bgbg bench convergence` or
//! `bgbg launch` writes holds [`PLACEMENT_CSV`] (one row per component and
//! run: its signed final error in the table frame), and the in-process ones
//! [`LOSS_CSV`] (the normalised loss per step) and [`TIMING_CSV`] (planner
//! time per component).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use world_state::{goal_loss, pose_feature, wrap_angle, yaw_of, Scenario};

use crate::episode::Episode;
use crate::report::{plot_loss_curves, register_font, ReportError};

/// Per component and run: the final placement error.
pub const PLACEMENT_CSV: &str = "placement.csv";
/// Per run and step: the normalised goal loss.
pub const LOSS_CSV: &str = "loss.csv";
/// Per run: planner time per component.
pub const TIMING_CSV: &str = "timing.csv";

/// RAMP's SAT planner, seconds per component: the figure issue #12 quotes
/// for the paper's Fig. 5 (not in the paper's text; not measured here).
pub const RAMP_SAT_S_PER_COMPONENT: f64 = 6.9;
/// MRPP, seconds per component "measured on this class of machine", as
/// issue #12 quotes it (not in the paper's text; not measured here).
pub const MRPP_S_PER_COMPONENT: f64 = 1.0;

/// One component at the end of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlacementRow {
    /// The run: its seed, or a cell's name.
    pub run: String,
    /// The component's name.
    pub component: String,
    /// Within `ε_g` of its goal (goal loss, equation `eq:goal`).
    pub placed: bool,
    /// `x − x*` in the table frame, mm.
    pub dx_mm: f64,
    /// `y − y*`, mm.
    pub dy_mm: f64,
    /// `ψ − ψ*` wrapped into (−180, 180], degrees.
    pub dyaw_deg: f64,
}

impl PlacementRow {
    /// The row of component `name` at `pose` with goal `goal`.
    #[must_use]
    pub fn new(
        run: &str,
        name: &str,
        pose: &Isometry3<f64>,
        goal: &Isometry3<f64>,
        eps_g: f64,
    ) -> Self {
        let d = pose.translation.vector - goal.translation.vector;
        Self {
            run: run.to_owned(),
            component: name.to_owned(),
            placed: goal_loss(&pose_feature(pose), &pose_feature(goal)) <= eps_g,
            dx_mm: d.x * 1000.0,
            dy_mm: d.y * 1000.0,
            dyaw_deg: wrap_angle(yaw_of(pose) - yaw_of(goal)).to_degrees(),
        }
    }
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

/// Mean, population standard deviation and RMSE of signed errors, as the
/// paper's Table I gives them (its figures satisfy `RMSE² = mean² + std²`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Values.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Root of the mean square.
    pub rmse: f64,
}

impl ErrorStats {
    /// The statistics of `values`; `None` when there are none.
    #[must_use]
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        #[allow(clippy::cast_precision_loss)]
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        let ms = values.iter().map(|v| v * v).sum::<f64>() / n;
        Some(Self {
            n: values.len(),
            mean,
            std: var.sqrt(),
            rmse: ms.sqrt(),
        })
    }
}

/// Table I over a set of placement rows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TableOne {
    /// Components in the rows, placed or not.
    pub components: usize,
    /// Of them placed (the table's population).
    pub placed: usize,
    /// Runs.
    pub runs: usize,
    /// X error, mm.
    pub x_mm: Option<ErrorStats>,
    /// Y error, mm.
    pub y_mm: Option<ErrorStats>,
    /// Yaw error, degrees.
    pub yaw_deg: Option<ErrorStats>,
}

impl TableOne {
    /// Table I of `rows`: statistics over the placed components only.
    #[must_use]
    pub fn of(rows: &[PlacementRow]) -> Self {
        let placed: Vec<&PlacementRow> = rows.iter().filter(|r| r.placed).collect();
        let col = |f: fn(&PlacementRow) -> f64| placed.iter().map(|r| f(r)).collect::<Vec<_>>();
        let mut runs: Vec<&str> = rows.iter().map(|r| r.run.as_str()).collect();
        runs.sort_unstable();
        runs.dedup();
        Self {
            components: rows.len(),
            placed: placed.len(),
            runs: runs.len(),
            x_mm: ErrorStats::of(&col(|r| r.dx_mm)),
            y_mm: ErrorStats::of(&col(|r| r.dy_mm)),
            yaw_deg: ErrorStats::of(&col(|r| r.dyaw_deg)),
        }
    }

    /// The table in Markdown, laid out as the paper's.
    #[must_use]
    pub fn markdown(&self) -> String {
        let cell = |s: Option<ErrorStats>, f: fn(&ErrorStats) -> String| {
            s.as_ref().map_or("—".to_owned(), f)
        };
        let mut out = String::from("| | X (mm) | Y (mm) | yaw (deg) |\n|---|---|---|---|\n");
        let _ = writeln!(
            out,
            "| Mean ± Std. | {} | {} | {} |",
            cell(self.x_mm, |s| format!("{:.2} ± {:.2}", s.mean, s.std)),
            cell(self.y_mm, |s| format!("{:.2} ± {:.2}", s.mean, s.std)),
            cell(self.yaw_deg, |s| format!("{:.2} ± {:.2}", s.mean, s.std)),
        );
        let _ = writeln!(
            out,
            "| RMSE | {} | {} | {} |",
            cell(self.x_mm, |s| format!("{:.2}", s.rmse)),
            cell(self.y_mm, |s| format!("{:.2}", s.rmse)),
            cell(self.yaw_deg, |s| format!("{:.2}", s.rmse)),
        );
        out
    }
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

/// Gaussian kernel density of `values` at `at`, Silverman's bandwidth.
fn density(values: &[f64], at: &[f64]) -> Vec<f64> {
    let Some(s) = ErrorStats::of(values) else {
        return vec![0.0; at.len()];
    };
    #[allow(clippy::cast_precision_loss)]
    let n = values.len() as f64;
    let h = (1.06 * s.std * n.powf(-0.2)).max(1e-6);
    at.iter()
        .map(|x| {
            values
                .iter()
                .map(|v| (-0.5 * ((x - v) / h).powi(2)).exp())
                .sum::<f64>()
                / (n * h * (2.0 * std::f64::consts::PI).sqrt())
        })
        .collect()
}

fn plot_error<T>(path: &Path) -> impl Fn(T) -> ReportError + '_
where
    T: std::fmt::Display,
{
    move |e| ReportError::Plot {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// One error of a placement row.
type Column = fn(&PlacementRow) -> f64;

/// Fig. 7: violins of the X, Y (mm) and yaw (degrees) errors of the placed
/// components, with each one's mean marked.
///
/// # Errors
/// [`ReportError::Plot`].
pub fn plot_violins(path: &Path, rows: &[PlacementRow]) -> Result<(), ReportError> {
    register_font();
    let fail = plot_error(path);
    let placed: Vec<&PlacementRow> = rows.iter().filter(|r| r.placed).collect();
    let root = BitMapBackend::new(path, (1200, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(&fail)?;
    let panels = root.split_evenly((1, 3));
    let columns: [(&str, Column); 3] = [
        ("X error (mm)", |r| r.dx_mm),
        ("Y error (mm)", |r| r.dy_mm),
        ("yaw error (deg)", |r| r.dyaw_deg),
    ];
    for (panel, (label, f)) in panels.iter().zip(columns) {
        let values: Vec<f64> = placed.iter().map(|r| f(r)).collect();
        let (lo, hi) = values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(*v), b.max(*v))
            });
        let (lo, hi) = if lo.is_finite() && hi > lo {
            let pad = 0.1 * (hi - lo);
            (lo - pad, hi + pad)
        } else if lo.is_finite() {
            (lo - 1.0, lo + 1.0)
        } else {
            (-1.0, 1.0)
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(label, ("sans-serif", 22))
            .margin(12)
            .y_label_area_size(56)
            .x_label_area_size(24)
            .build_cartesian_2d(-1.0..1.0, lo..hi)
            .map_err(&fail)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_x_axis()
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(&fail)?;
        #[allow(clippy::cast_precision_loss)]
        let ys: Vec<f64> = (0..=200)
            .map(|i| lo + (hi - lo) * i as f64 / 200.0)
            .collect();
        let d = density(&values, &ys);
        let peak = d.iter().copied().fold(0.0, f64::max).max(1e-12);
        let outline: Vec<(f64, f64)> = ys
            .iter()
            .zip(&d)
            .map(|(y, w)| (0.8 * w / peak, *y))
            .chain(ys.iter().zip(&d).rev().map(|(y, w)| (-0.8 * w / peak, *y)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                outline.clone(),
                RGBColor(70, 130, 180).mix(0.5).filled(),
            )))
            .map_err(&fail)?;
        chart
            .draw_series(std::iter::once(PathElement::new(outline, BLACK)))
            .map_err(&fail)?;
        if let Some(s) = ErrorStats::of(&values) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    [(-0.5, s.mean), (0.5, s.mean)],
                    BLACK.stroke_width(2),
                )))
                .map_err(&fail)?;
        }
        chart
            .draw_series(
                values
                    .iter()
                    .map(|v| Circle::new((0.0, *v), 2, BLACK.mix(0.4).filled())),
            )
            .map_err(&fail)?;
    }
    root.present().map_err(&fail)?;
    Ok(())
}

/// Fig. 5: the spread of our per-component planning time beside the
/// anchors issue #12 quotes for MRPP and RAMP's SAT planner (points, not
/// measured here), on a log axis in seconds.
///
/// # Errors
/// [`ReportError::Plot`].
pub fn plot_timing(path: &Path, rows: &[TimingRow]) -> Result<(), ReportError> {
    register_font();
    let fail = plot_error(path);
    let mut us: Vec<f64> = rows
        .iter()
        .map(|r| r.planner_us_per_component)
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    us.sort_by(f64::total_cmp);
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(&fail)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("planning time per component", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(-0.5..2.5, (1e-6..100.0).log_scale())
        .map_err(&fail)?;
    let names = ["BGBG (measured here)", "MRPP (quoted)", "RAMP SAT (quoted)"];
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(3)
        .x_label_formatter(&|x: &f64| {
            let i = x.round();
            if (x - i).abs() < 0.01 && (0.0..=2.0).contains(&i) {
                #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                names[i as usize].to_owned()
            } else {
                String::new()
            }
        })
        .y_desc("seconds per component")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(&fail)?;
    if !us.is_empty() {
        let q = |p: f64| {
            #[allow(
                clippy::cast_precision_loss,
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss
            )]
            let i = ((us.len() - 1) as f64 * p).round() as usize;
            us[i] * 1e-6
        };
        let (min, q1, med, q3, max) = (q(0.0), q(0.25), q(0.5), q(0.75), q(1.0));
        let blue = RGBColor(70, 130, 180);
        chart
            .draw_series([
                Rectangle::new([(-0.25, q1), (0.25, q3)], blue.mix(0.5).filled()),
                Rectangle::new([(-0.25, q1), (0.25, q3)], BLACK.stroke_width(1)),
            ])
            .map_err(&fail)?;
        chart
            .draw_series([
                PathElement::new([(-0.25, med), (0.25, med)], BLACK.stroke_width(2)),
                PathElement::new([(0.0, min), (0.0, q1)], BLACK.stroke_width(1)),
                PathElement::new([(0.0, q3), (0.0, max)], BLACK.stroke_width(1)),
                PathElement::new([(-0.1, min), (0.1, min)], BLACK.stroke_width(1)),
                PathElement::new([(-0.1, max), (0.1, max)], BLACK.stroke_width(1)),
            ])
            .map_err(&fail)?;
    }
    let red = RGBColor(200, 60, 40);
    chart
        .draw_series([
            Circle::new((1.0, MRPP_S_PER_COMPONENT), 6, red.filled()),
            Circle::new((2.0, RAMP_SAT_S_PER_COMPONENT), 6, red.filled()),
        ])
        .map_err(&fail)?;
    root.present().map_err(&fail)?;
    Ok(())
}

/// What `bgbg report` wrote.
#[derive(Debug, Clone)]
pub struct Report {
    /// Table I.
    pub table: TableOne,
    /// The Markdown page.
    pub page: PathBuf,
}

/// `bgbg report`: read `dirs`, write Table I, the figures and `report.md`
/// into `out`.
///
/// # Errors
/// No run directory holds any of the files, a file does not parse, or an
/// output cannot be written.
pub fn report(dirs: &[PathBuf], out: &Path) -> Result<Report, ReportError> {
    let runs = read_runs(dirs)?;
    if runs.placement.is_empty() && runs.loss.is_empty() && runs.timing.is_empty() {
        return Err(ReportError::NoRunFiles {
            dirs: dirs
                .iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    crate::report::ensure_dir(out)?;
    let table = TableOne::of(&runs.placement);
    let mut page = String::from("# BGBG evaluation report\n\n");
    let _ = writeln!(
        page,
        "Generated by `bgbg {} report` from: {}.\n",
        env!("CARGO_PKG_VERSION"),
        dirs.iter()
            .map(|d| format!("`{}`", d.display()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if !runs.empty.is_empty() {
        let _ = writeln!(
            page,
            "Without any of the run files (left out): {}.\n",
            runs.empty
                .iter()
                .map(|d| format!("`{}`", d.display()))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let _ = writeln!(
        page,
        "## Table I: final placement error\n\nOver the {} placed of {} components in {} runs \
         (signed error of the final pose from the goal in the table frame; std. is the \
         population standard deviation, as in the paper, whose real-robot figures over 44 \
         beams are X 0.11 ± 7.32 mm, Y 3.42 ± 9.50 mm, yaw −0.05 ± 1.46°).\n",
        table.placed, table.components, table.runs
    );
    page += &table.markdown();
    if !runs.placement.is_empty() {
        plot_violins(&out.join("errors.png"), &runs.placement)?;
        page += "\n## Fig. 7: error distributions\n\n![violins of the X, Y and yaw errors](errors.png)\n";
    }
    let mut curves: Vec<(String, Vec<f64>)> = Vec::new();
    for r in &runs.loss {
        match curves.last_mut() {
            Some((run, curve)) if *run == r.run => curve.push(r.normalised_loss),
            _ => curves.push((r.run.clone(), vec![r.normalised_loss])),
        }
    }
    if !curves.is_empty() {
        let only: Vec<Vec<f64>> = curves.into_iter().map(|(_, c)| c).collect();
        plot_loss_curves(
            &out.join("loss.png"),
            &format!("normalised goal loss, {} runs", only.len()),
            &only,
        )?;
        page += "\n## Fig. 4: the loss staircase\n\n![normalised goal loss per step](loss.png)\n";
    }
    if !runs.timing.is_empty() {
        plot_timing(&out.join("timing.png"), &runs.timing)?;
        let us: Vec<f64> = runs
            .timing
            .iter()
            .map(|r| r.planner_us_per_component)
            .collect();
        let mut sorted = us.clone();
        sorted.sort_by(f64::total_cmp);
        let _ = writeln!(
            page,
            "\n## Fig. 5: planning time per component\n\nBGBG, measured in these runs: median \
             {:.1} µs over {} runs (time inside the planner ticks of all arms, divided by the \
             components). MRPP (about {MRPP_S_PER_COMPONENT} s per component) and RAMP's SAT \
             planner (about {RAMP_SAT_S_PER_COMPONENT} s) are the figures issue #12 quotes for the \
             paper's Fig. 5; they are not in the paper's text and were not measured here.\n\n\
             ![planning time per component](timing.png)",
            sorted[sorted.len() / 2],
            sorted.len()
        );
    }
    let page_path = out.join("report.md");
    std::fs::write(&page_path, page).map_err(|source| ReportError::Io {
        path: page_path.display().to_string(),
        source,
    })?;
    crate::report::write_json(&out.join("table1.json"), &table)?;
    Ok(Report {
        table,
        page: page_path,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_state::table_pose;

    fn row(run: &str, placed: bool, dx: f64, dy: f64, dyaw: f64) -> PlacementRow {
        PlacementRow {
            run: run.into(),
            component: "beam".into(),
            placed,
            dx_mm: dx,
            dy_mm: dy,
            dyaw_deg: dyaw,
        }
    }

    #[test]
    fn table_one_is_over_placed_components_with_population_std() {
        let rows = [
            row("1", true, 1.0, 0.0, 2.0),
            row("1", true, -1.0, 0.0, -2.0),
            row("2", true, 3.0, 6.0, 0.0),
            row("2", false, 500.0, 500.0, 90.0),
        ];
        let t = TableOne::of(&rows);
        assert_eq!((t.components, t.placed, t.runs), (4, 3, 2));
        let x = t.x_mm.expect("x");
        assert!((x.mean - 1.0).abs() < 1e-12);
        assert!((x.std - (8.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((x.rmse - (11.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let y = t.y_mm.expect("y");
        assert!((y.mean - 2.0).abs() < 1e-12 && (y.rmse - 12f64.sqrt()).abs() < 1e-12);
        // RMSE² = mean² + std², the identity the paper's Table I satisfies.
        for s in [x, y, t.yaw_deg.expect("yaw")] {
            assert!((s.rmse.powi(2) - s.mean.powi(2) - s.std.powi(2)).abs() < 1e-9);
        }
        let md = t.markdown();
        assert!(
            md.contains("| Mean ± Std. | 1.00 ± 1.63 | 2.00 ± 2.83 | 0.00 ± 1.63 |"),
            "{md}"
        );
        assert!(md.contains("| RMSE | 1.91 | 3.46 | 1.63 |"), "{md}");
        assert!(TableOne::of(&[]).x_mm.is_none());
    }

    #[test]
    fn a_row_is_the_signed_error_in_the_table_frame_with_wrapped_yaw() {
        let goal = table_pose(0.3, -0.2, 0.021, 179f64.to_radians());
        let pose = table_pose(0.302, -0.203, 0.021, (-179f64).to_radians());
        let r = PlacementRow::new("7", "pin", &pose, &goal, 2e-3);
        assert!((r.dx_mm - 2.0).abs() < 1e-9 && (r.dy_mm + 3.0).abs() < 1e-9);
        assert!((r.dyaw_deg - 2.0).abs() < 1e-9, "{}", r.dyaw_deg);
        assert!(r.placed);
        let far = table_pose(0.5, -0.2, 0.021, 179f64.to_radians());
        assert!(!PlacementRow::new("7", "pin", &far, &goal, 2e-3).placed);
    }

    #[test]
    fn the_report_reads_run_directories_and_writes_the_table_figures_and_page() {
        let dir = tempfile::tempdir().expect("dir");
        let a = dir.path().join("a");
        let b = dir.path().join("b");
        let empty = dir.path().join("empty");
        for d in [&a, &b, &empty] {
            std::fs::create_dir_all(d).expect("dir");
        }
        write_rows(
            &a.join(PLACEMENT_CSV),
            &[
                row("0", true, 1.0, 0.0, 2.0),
                row("0", true, -1.0, 0.0, -2.0),
            ],
        )
        .expect("write");
        write_rows(&b.join(PLACEMENT_CSV), &[row("0", true, 3.0, 6.0, 0.0)]).expect("write");
        let loss: Vec<LossRow> = (0..5)
            .map(|s| LossRow {
                run: "0".into(),
                step: s,
                normalised_loss: 1.0 - f64::from(s) * 0.25,
            })
            .collect();
        write_rows(&a.join(LOSS_CSV), &loss).expect("write");
        write_rows(
            &a.join(TIMING_CSV),
            &[TimingRow {
                run: "0".into(),
                planner_us_per_component: 20.0,
            }],
        )
        .expect("write");
        let out = dir.path().join("report");
        let r = report(&[a.clone(), b.clone(), empty.clone()], &out).expect("report");
        // Seed 0 of a and seed 0 of b are two runs.
        assert_eq!((r.table.placed, r.table.runs), (3, 2));
        let page = std::fs::read_to_string(&r.page).expect("page");
        assert!(page.contains("| RMSE | 1.91 | 3.46 | 1.63 |"), "{page}");
        assert!(page.contains("median 20.0 µs over 1 runs"), "{page}");
        assert!(
            page.contains("empty"),
            "the directory without files is named"
        );
        for png in ["errors.png", "loss.png", "timing.png"] {
            let img = image::open(out.join(png)).expect(png).to_rgb8();
            let distinct: std::collections::HashSet<_> = img.pixels().map(|p| p.0).collect();
            assert!(
                distinct.len() > 20,
                "{png} is not blank ({} colours)",
                distinct.len()
            );
        }
        // Nothing to report, or a broken file: errors, not panics.
        assert!(report(&[empty], &out).is_err());
        std::fs::write(b.join(PLACEMENT_CSV), "run,component\n1").expect("write");
        assert!(report(&[b], &out).is_err());
    }
}
