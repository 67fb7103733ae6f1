//! The paper's figures from run files: the loss staircase of Fig. 4 (and
//! `bgbg run`'s and `bgbg bench convergence`'s loss plots), the
//! planning-time boxes of Fig. 5 and the error violins of Fig. 7 (PNG).

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::experiments::assembly::CONVERGENCE_THRESHOLD;
use crate::experiments::placement_error::{ErrorStats, PlacementRow};
use crate::experiments::run_files::{ReportError, TimingRow};

/// Font for plot text (DejaVu Sans, see `assets/fonts/DejaVu-LICENSE`).
const FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// The paper's MRPP baseline of Fig. 5, as its related work cites it.
pub const MRPP_SOURCE: &str = "Hartmann et al. (2025), the Multi-Robot Path Planning Benchmark";
/// The paper's RAMP baseline of Fig. 5 (the SAT solver RAMP plans its tasks
/// with), as its related work cites it.
pub const RAMP_SOURCE: &str = "Collins et al. (2023), \"RAMP: A Benchmark for Evaluating \
     Robotic Assembly Manipulation and Planning\"";
/// RAMP's SAT planner ([`RAMP_SOURCE`]), seconds per component: a figure
/// quoted to this project for the paper's Fig. 5 without a source (not in
/// the paper's text; not measured here).
pub const RAMP_SAT_S_PER_COMPONENT: f64 = 6.9;
/// MRPP ([`MRPP_SOURCE`]), seconds per component "measured on this class of
/// machine": a figure quoted to this project for the paper's Fig. 5 without
/// a source (not in the paper's text; not measured here).
pub const MRPP_S_PER_COMPONENT: f64 = 1.0;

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

/// Fig. 5: the spread of our per-component planning time beside the quoted
/// figures of MRPP and RAMP's SAT planner ([`MRPP_S_PER_COMPONENT`],
/// [`RAMP_SAT_S_PER_COMPONENT`]: points, not measured here), on a log axis
/// in seconds.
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
