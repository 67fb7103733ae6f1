//! `bgbg calibrate camera`: each camera's pose in the table frame from the
//! surveyed tags in its frames (`tag_filter::calibrate::camera`), the
//! cameras compared on the tags they share
//! (`tag_filter::calibrate::agreement`), and the poses written into a copy
//! of the scenario.

use std::collections::HashMap;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use tag_filter::calibrate::agreement::{compare, CameraView, Thresholds, Verdict};
use tag_filter::calibrate::camera::{solve_camera, CameraFit};
use tag_filter::calibrate::{FitOptions, TagCorners};
use tag_filter::camera::Intrinsics;
use world_state::scenario::{CalibrationUpdates, CameraUpdate};
use world_state::CameraSpec;

use super::frames::FrameFeed;
use super::{change, show_pose, show_sigma, surveyed_tags, OutputArgs};
use crate::cell::join_as_tool;

/// Options of `bgbg calibrate camera`.
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArgs {
    /// The scenario, the output and the cell.
    #[command(flatten)]
    pub output: OutputArgs,
    /// The cameras to calibrate (repeat the option; default: every camera
    /// of the scenario not on a pan/tilt head).
    #[arg(long = "camera")]
    pub cameras: Vec<String>,
    /// Frames per camera.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub frames: u32,
}

/// The cameras to calibrate: those named, else every fixed one.
fn chosen<'a>(all: &'a [CameraSpec], names: &[String]) -> Result<Vec<&'a CameraSpec>> {
    if names.is_empty() {
        let fixed: Vec<&CameraSpec> = all.iter().filter(|c| c.head.is_none()).collect();
        if fixed.is_empty() {
            bail!("the scenario has no fixed camera (a camera on a head: `bgbg calibrate head`)");
        }
        return Ok(fixed);
    }
    names
        .iter()
        .map(|n| {
            let camera = all.iter().find(|c| &c.name == n).with_context(|| {
                let known: Vec<&str> = all.iter().map(|c| c.name.as_str()).collect();
                format!(
                    "no camera `{n}` in the scenario (it has: {})",
                    known.join(", ")
                )
            })?;
            if camera.head.is_some() {
                bail!("camera `{n}` sits on a pan/tilt head: use `bgbg calibrate head {n}`");
            }
            Ok(camera)
        })
        .collect()
}

/// Print one camera's fit.
fn report(camera: &CameraSpec, fit: &CameraFit) {
    let (mm, deg) = change(&camera.pose, &fit.camera_in_table);
    let s = &fit.sigma_translation_m;
    let r = &fit.sigma_rotation_deg;
    out!(
        "camera {}: {}",
        camera.name,
        show_pose(&fit.camera_in_table)
    );
    out!(
        "  reprojection: rms {:.3} px, max {:.3} px over {} corners in {} frames ({} dropped)",
        fit.rms_px,
        fit.max_px,
        fit.corners_used,
        fit.frames_used,
        fit.dropped.len()
    );
    out!("  sigma: {}", show_sigma(s, r));
    let per_tag: Vec<String> = fit
        .per_tag
        .iter()
        .map(|(id, px)| format!("{id}: {px:.3}"))
        .collect();
    out!("  per tag rms px: {}", per_tag.join(", "));
    out!("  change from the scenario's pose: {mm:.1} mm, {deg:.2} deg");
}

/// Run `bgbg calibrate camera`.
///
/// # Errors
/// A bad scenario or output, no frames, a failed solve.
pub async fn calibrate_camera(args: &CameraArgs) -> Result<ExitCode> {
    let (scenario, text) = args.output.load()?;
    let tags = surveyed_tags(&scenario)?;
    let cameras = chosen(&scenario.perception.cameras, &args.cameras)?;
    let keys = args.output.cell.keys()?;
    let node = join_as_tool(&keys, &args.output.cell.hub, "calibrate").await?;
    let mut feeds = Vec::with_capacity(cameras.len());
    for c in &cameras {
        feeds.push(FrameFeed::open(&node, &c.name).await?);
    }
    let surveyed: HashMap<u32, f64> = tags.iter().map(|t| (t.id, t.size)).collect();
    let mut updates = CalibrationUpdates::default();
    let mut views = Vec::new();
    for (camera, feed) in cameras.iter().zip(&mut feeds) {
        let intrinsics = Intrinsics::of_camera(camera)
            .with_context(|| format!("camera `{}`'s intrinsics", camera.name))?;
        let mut frames: Vec<Vec<TagCorners>> = Vec::new();
        let mut after = bus::now_us();
        while frames.len() < args.frames as usize {
            let seen = tokio::select! {
                seen = feed.next_after(after) => seen?,
                _ = tokio::signal::ctrl_c() => bail!("interrupted"),
            };
            after = seen.stamp_us;
            let mine: Vec<TagCorners> = seen
                .tags
                .into_iter()
                .filter(|t| surveyed.contains_key(&t.id))
                .collect();
            if !mine.is_empty() {
                frames.push(mine);
            }
        }
        let fit = solve_camera(&intrinsics, &tags, &frames, &FitOptions::default())
            .with_context(|| format!("camera `{}`", camera.name))?;
        report(camera, &fit);
        // Every frame's surveyed tags, for the agreement.
        views.push(
            CameraView::from_frames(
                &camera.name,
                &intrinsics,
                fit.camera_in_table,
                &frames,
                &surveyed,
            )
            .with_context(|| format!("camera `{}`'s view of the tags", camera.name))?,
        );
        updates.cameras.push(CameraUpdate {
            camera: camera.name.clone(),
            pose: fit.camera_in_table,
            note: format!(
                "by `bgbg calibrate camera`: rms {:.3} px over {} frames, {} surveyed tags",
                fit.rms_px,
                fit.frames_used,
                fit.per_tag.len()
            ),
        });
    }
    if views.len() > 1 {
        let agreement = compare(&views, &Thresholds::default())?;
        for c in &agreement.cameras {
            out!(
                "agreement {}: {} shared tags, median {:.1} mm / {:.2} deg, max {:.1} mm / {:.2} deg",
                c.name,
                c.tags,
                c.median_mm,
                c.median_deg,
                c.max_mm,
                c.max_deg
            );
        }
        match &agreement.verdict {
            Verdict::NothingShared => out!("agreement: no tag seen by two cameras"),
            Verdict::Agree => out!("agreement: every camera agrees"),
            Verdict::Disagrees {
                camera,
                median_mm,
                median_deg,
            } => out!(
                "agreement: camera {camera} DISAGREES with the others by {median_mm:.1} mm, \
                 {median_deg:.2} deg (median over shared tags)"
            ),
            Verdict::Undecided { cameras } => out!(
                "agreement: cameras beyond the thresholds, none alone to blame: {}",
                cameras.join(", ")
            ),
        }
    }
    args.output.write(&text, &updates)?;
    Ok(ExitCode::SUCCESS)
}
