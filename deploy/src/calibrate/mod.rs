//! `bgbg calibrate`: measure where a running cell's cameras and arm bases
//! are, from AprilTags, and write the measurements into a copy of the
//! scenario (never over the original; `docs/calibration.md`):
//!
//! - [`camera`]: each camera's pose in the table frame from the surveyed
//!   tags (`[[calibration.tag]]`), with the cameras' agreement;
//! - [`arm`]: an arm's base in the table frame (and its tool tag's offset)
//!   from joint poses the arm visits through its bridge ([`poses`]);
//! - [`head`]: a pan/tilt head's `camera_in_tilt` from views at several
//!   angles.
//!
//! The solvers are `tag_filter::calibrate`'s; this module only moves
//! frames, joints and joint targets and writes the file.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use nalgebra::Isometry3;
use tag_filter::calibrate::SurveyedTag;
use world_state::scenario::CalibrationUpdates;
use world_state::Scenario;

use crate::cell::CellArgs;

pub mod arm;
pub mod camera;
pub mod frames;
pub mod head;
pub mod poses;

/// `bgbg calibrate ...`.
#[derive(Debug, clap::Subcommand)]
pub enum CalibrateCommand {
    /// Each camera's pose in the table frame from the surveyed tags
    /// (`[[calibration.tag]]`) in its frames; prints the fit and the cameras'
    /// agreement and writes the poses into a copy of the scenario.
    Camera(camera::CameraArgs),
    /// An arm's base in the table frame: the arm visits joint poses through
    /// its bridge (joint targets; no agent may run for it), the camera sees
    /// its tool tag at each, and the hand-eye problem AX = ZB is solved.
    Arm(arm::ArmArgs),
    /// A pan/tilt head's `camera_in_tilt` from views of the surveyed tags at
    /// several head angles.
    Head(head::HeadArgs),
}

/// The options every calibration shares: the scenario the cell runs on,
/// where to write the calibrated copy, and the cell.
#[derive(Debug, Clone, clap::Args)]
pub struct OutputArgs {
    /// The scenario the cell runs on (TOML): its current estimates and the
    /// calibration tags.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Write the calibrated copy of the scenario here (never over
    /// `--scenario`).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace `--out` if it exists.
    #[arg(long)]
    pub force: bool,
    /// The cell.
    #[command(flatten)]
    pub cell: CellArgs,
}

impl OutputArgs {
    /// The scenario and its text, after checking that `--out` may be
    /// written ([`check_out`]).
    ///
    /// # Errors
    /// An unreadable or invalid scenario; an `--out` that may not be
    /// written.
    pub fn load(&self) -> Result<(Scenario, String)> {
        check_out(&self.scenario, &self.out, self.force)?;
        let text = std::fs::read_to_string(&self.scenario)
            .with_context(|| format!("reading {}", self.scenario.display()))?;
        let scenario = Scenario::load(&self.scenario)?;
        Ok((scenario, text))
    }

    /// Write `updates` into `text` and the result to `--out`.
    ///
    /// # Errors
    /// The write-back failing (a value not written in the file), or the
    /// file not written.
    pub fn write(&self, text: &str, updates: &CalibrationUpdates) -> Result<()> {
        check_out(&self.scenario, &self.out, self.force)?;
        let calibrated = world_state::scenario::write_calibrated(text, updates)
            .context("writing the calibration into the scenario")?;
        std::fs::write(&self.out, calibrated)
            .with_context(|| format!("writing {}", self.out.display()))?;
        out!("wrote {}", self.out.display());
        Ok(())
    }
}

/// Refuse to write the calibrated copy over the scenario itself, or over an
/// existing file unless `force`.
///
/// # Errors
/// `out` is `scenario` (by path or by file), or exists without `force`.
pub fn check_out(scenario: &Path, out: &Path, force: bool) -> Result<()> {
    let same = out == scenario
        || matches!(
            (std::fs::canonicalize(scenario), std::fs::canonicalize(out)),
            (Ok(a), Ok(b)) if a == b
        );
    if same {
        bail!(
            "--out {} is the scenario itself: a calibration is written into a copy, never over \
             the original",
            out.display()
        );
    }
    if out.exists() && !force {
        bail!(
            "--out {} exists: choose another file or add --force to replace it",
            out.display()
        );
    }
    Ok(())
}

/// The scenario's surveyed calibration tags, for the solvers.
///
/// # Errors
/// A scenario without `[[calibration.tag]]` (or a board).
pub fn surveyed_tags(scenario: &Scenario) -> Result<Vec<SurveyedTag>> {
    if scenario.calibration.is_empty() {
        bail!(
            "the scenario has no surveyed calibration tags: add `[[calibration.tag]]` entries (or a \
             `[calibration.board]`; docs/scenarios.md)"
        );
    }
    Ok(scenario
        .calibration
        .iter()
        .map(|t| SurveyedTag {
            id: t.id,
            size: t.size,
            pose: t.pose,
        })
        .collect())
}

/// `(position mm, angle deg)` from `a` to `b`.
#[must_use]
pub fn change(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let (m, rad) = tag_filter::calibrate::pose_difference(a, b);
    (m * 1000.0, rad.to_degrees())
}

/// A fit's standard deviations, translation (m, printed in mm) and
/// rotation (deg), as one line's text.
#[must_use]
pub fn show_sigma(
    translation_m: &nalgebra::Vector3<f64>,
    rotation_deg: &nalgebra::Vector3<f64>,
) -> String {
    let (s, r) = (translation_m * 1e3, rotation_deg);
    format!(
        "translation [{:.2}, {:.2}, {:.2}] mm, rotation [{:.3}, {:.3}, {:.3}] deg",
        s.x, s.y, s.z, r.x, r.y, r.z
    )
}

/// A pose as `[x, y, z] m, rpy [r, p, y] deg` (fixed axes, as the scenario
/// writes it).
#[must_use]
pub fn show_pose(p: &Isometry3<f64>) -> String {
    let t = p.translation.vector;
    let (r, pi, y) = p.rotation.euler_angles();
    format!(
        "[{:.4}, {:.4}, {:.4}] m, rpy [{:.3}, {:.3}, {:.3}] deg",
        t.x,
        t.y,
        t.z,
        r.to_degrees(),
        pi.to_degrees(),
        y.to_degrees()
    )
}

/// Run a `bgbg calibrate` command.
///
/// # Errors
/// What the command reports.
pub async fn execute(command: &CalibrateCommand) -> Result<std::process::ExitCode> {
    match command {
        CalibrateCommand::Camera(args) => camera::calibrate_camera(args).await,
        CalibrateCommand::Arm(args) => arm::calibrate_arm(args).await,
        CalibrateCommand::Head(args) => head::calibrate_head(args).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_calibrated_copy_never_goes_over_the_scenario_or_an_existing_file() {
        let dir = tempfile::tempdir().expect("dir");
        let scenario = dir.path().join("cell.toml");
        std::fs::write(&scenario, "x").expect("write");
        let err = check_out(&scenario, &scenario, true).expect_err("same path");
        assert!(err.to_string().contains("is the scenario itself"), "{err}");
        // The same file by another path.
        let other = dir.path().join(".").join("cell.toml");
        assert!(check_out(&scenario, &other, true).is_err());
        let out = dir.path().join("calibrated.toml");
        check_out(&scenario, &out, false).expect("a new file");
        std::fs::write(&out, "y").expect("write");
        let err = check_out(&scenario, &out, false).expect_err("exists");
        assert!(err.to_string().contains("--force"), "{err}");
        check_out(&scenario, &out, true).expect("forced");
    }
}
