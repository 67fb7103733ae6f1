//! The final placement error of a component (the signed error of its final
//! pose from its goal in the table frame) and the paper's Table I over many:
//! mean, standard deviation and RMSE of the X and Y error, mm, and the yaw
//! error, degrees, over every placed component.

use std::fmt::Write as _;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use world_state::{goal_loss, pose_feature, wrap_angle, yaw_of};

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
}
