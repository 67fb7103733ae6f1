//! `bgbg calibrate head CAMERA`: a pan/tilt head's `camera_in_tilt` (and,
//! with `--solve-base`, the head's base) from views of the surveyed tags at
//! several head angles. The head moves by its own driver (or the simulated
//! sweep); every frame carries the angles it was taken at (`bgbg.Frame`
//! `pan_tilt`), and a frame becomes a view when its angles differ from
//! every view's so far (`tag_filter::calibrate::head`).

use std::collections::HashSet;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use tag_filter::calibrate::head::{solve_head, HeadBase, HeadView};
use tag_filter::calibrate::FitOptions;
use tag_filter::camera::Intrinsics;
use world_state::scenario::{CalibrationUpdates, HeadUpdate};

use super::frames::FrameFeed;
use super::{change, show_pose, show_sigma, surveyed_tags, OutputArgs};
use crate::cell::join_as_tool;

/// Options of `bgbg calibrate head`.
#[derive(Debug, Clone, clap::Args)]
pub struct HeadArgs {
    /// The camera on the head (its name in the scenario).
    pub camera: String,
    /// The scenario, the output and the cell.
    #[command(flatten)]
    pub output: OutputArgs,
    /// Views to collect, each at head angles of its own.
    #[arg(long, default_value_t = 12, value_parser = clap::value_parser!(u32).range(2..=500))]
    pub views: u32,
    /// A frame is a new view when its pan or tilt differs from every view's
    /// so far by at least this, degrees.
    #[arg(long, default_value_t = 2.0)]
    pub min_separation_deg: f64,
    /// Solve the head's base too (needs views at several pans and tilts);
    /// by default the scenario's base is kept.
    #[arg(long)]
    pub solve_base: bool,
}

/// Whether angles `a` differ from every one of `views` by at least
/// `separation` (rad) in pan or in tilt.
fn is_new(a: [f64; 2], views: &[HeadView], separation: f64) -> bool {
    views
        .iter()
        .all(|v| (v.pan - a[0]).abs() >= separation || (v.tilt - a[1]).abs() >= separation)
}

/// Run `bgbg calibrate head`.
///
/// # Errors
/// A bad scenario or output, a camera without a head, frames without head
/// angles, a failed solve.
pub async fn calibrate_head(args: &HeadArgs) -> Result<ExitCode> {
    let (scenario, text) = args.output.load()?;
    let tags = surveyed_tags(&scenario)?;
    let camera = scenario
        .perception
        .cameras
        .iter()
        .find(|c| c.name == args.camera)
        .with_context(|| format!("no camera `{}` in the scenario", args.camera))?;
    let Some(head) = &camera.head else {
        bail!(
            "camera `{}` sits on no pan/tilt head: use `bgbg calibrate camera --camera {}`",
            camera.name,
            camera.name
        );
    };
    if !(args.min_separation_deg.is_finite() && args.min_separation_deg > 0.0) {
        bail!("--min-separation-deg must be a positive number");
    }
    let intrinsics = Intrinsics::of_camera(camera)?;
    let keys = args.output.cell.keys()?;
    let node = join_as_tool(&keys, &args.output.cell.hub, "calibrate").await?;
    let mut feed = FrameFeed::open(&node, &camera.name).await?;
    let surveyed: HashSet<u32> = tags.iter().map(|t| t.id).collect();
    let separation = args.min_separation_deg.to_radians();
    let mut views: Vec<HeadView> = Vec::new();
    let mut after = bus::now_us();
    while views.len() < args.views as usize {
        let seen = tokio::select! {
            seen = feed.next_after(after) => seen?,
            _ = tokio::signal::ctrl_c() => bail!("interrupted"),
        };
        after = seen.stamp_us;
        let Some(angles) = seen.pan_tilt else {
            bail!(
                "camera `{}`'s frames carry no head angles (`pan_tilt`): is its head's driver \
                 running (`tag-filter camera --head-from-bus`)?",
                camera.name
            );
        };
        let mine: Vec<_> = seen
            .tags
            .into_iter()
            .filter(|t| surveyed.contains(&t.id))
            .collect();
        if !mine.is_empty() && is_new(angles, &views, separation) {
            views.push(HeadView {
                pan: angles[0],
                tilt: angles[1],
                frames: vec![mine],
            });
        }
    }
    let base = if args.solve_base {
        HeadBase::Solve
    } else {
        HeadBase::Known(head.base)
    };
    let fit = solve_head(&intrinsics, &tags, &views, base, &FitOptions::default())
        .with_context(|| format!("the head of camera `{}`", camera.name))?;
    let (mm, deg) = change(&head.camera_in_tilt, &fit.camera_in_tilt);
    let s = &fit.sigma_camera_translation_m;
    let r = &fit.sigma_camera_rotation_deg;
    out!(
        "camera {}: camera_in_tilt {}",
        camera.name,
        show_pose(&fit.camera_in_tilt)
    );
    out!(
        "  reprojection: rms {:.3} px, max {:.3} px over {} corners in {} views ({} dropped)",
        fit.rms_px,
        fit.max_px,
        fit.corners_used,
        fit.views_used,
        fit.dropped.len()
    );
    out!("  sigma: {}", show_sigma(s, r));
    out!("  change from the scenario's camera_in_tilt: {mm:.1} mm, {deg:.2} deg");
    if fit.base_solved {
        let (bmm, bdeg) = change(&head.base, &fit.base);
        out!(
            "  head base {} ({bmm:.1} mm, {bdeg:.2} deg from the scenario's)",
            show_pose(&fit.base)
        );
    }
    let updates = CalibrationUpdates {
        heads: vec![HeadUpdate {
            camera: camera.name.clone(),
            camera_in_tilt: fit.camera_in_tilt,
            base: fit.base_solved.then_some(fit.base),
            note: format!(
                "by `bgbg calibrate head`: rms {:.3} px over {} views",
                fit.rms_px, fit.views_used
            ),
        }],
        ..CalibrationUpdates::default()
    };
    args.output.write(&text, &updates)?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_is_new_only_when_its_angles_differ_from_every_other() {
        let view = |pan: f64, tilt: f64| HeadView {
            pan,
            tilt,
            frames: Vec::new(),
        };
        let sep = 2f64.to_radians();
        let views = vec![view(0.0, 0.0), view(0.1, 0.0)];
        assert!(!is_new([0.01, 0.01], &views, sep));
        assert!(is_new([0.05, 0.0], &views, sep));
        assert!(is_new([0.0, 0.05], &views, sep));
        assert!(is_new([0.0, 0.0], &[], sep));
    }
}
