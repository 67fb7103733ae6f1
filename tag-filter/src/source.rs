//! `tag-filter camera`: a camera process. It publishes grey frames
//! (`bgbg.Frame`, mono8) on `<prefix>/camera/<camera>/image`, which the
//! tag-filter service detects tags in (`docs/perception.md`). Its source
//! today is a sequence of image files, as a lab records them (PNG, JPEG,
//! PGM; files or directories in name order), replayed at a frame rate;
//! a live camera (V4L2) is not built yet.
//!
//! Each frame is stamped when it is published and numbered per camera. An
//! image that cannot be read, or is larger than a frame may be, is skipped
//! with the reason in the status (`last_error`, counter `bad_image`); the
//! process never stops for one.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{Frame, Keys, Node, Role};
use world_state::scenario::MAX_FRAME_PIXELS;

use crate::images::{files_of, load};

/// Options of `tag-filter camera`.
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArgs {
    /// Camera name: the scenario's `[[perception.camera]] name` whose
    /// intrinsics and pose the frames are for.
    #[arg(long, default_value = "top")]
    pub camera: String,
    /// Image files or directories (their images in name order) to publish
    /// as the camera's frames.
    #[arg(long = "images", required = true, num_args = 1..)]
    pub images: Vec<PathBuf>,
    /// Frames per second (of the cell's clock: `--speed` scales it).
    #[arg(long, default_value_t = 5.0)]
    pub fps: f64,
    /// Start over after the last image, until stopped.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// One image read into a frame's pixels, or why it was not.
fn frame_of(path: &Path, seq: u64) -> Result<Frame, String> {
    let grey = load(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (w, h) = (grey.width as u64, grey.height as u64);
    if w * h > MAX_FRAME_PIXELS {
        return Err(format!(
            "{}: {w}×{h} is more than a frame may carry ({MAX_FRAME_PIXELS} pixels); scale it down",
            path.display()
        ));
    }
    Ok(Frame {
        seq,
        stamp_us: bus::now_us(),
        width: u32::try_from(grey.width).map_err(|e| e.to_string())?,
        height: u32::try_from(grey.height).map_err(|e| e.to_string())?,
        pan_tilt: None,
        pixels: grey.pixels,
    })
}

/// Run the camera process until its images are done (or, with `--loop`,
/// until stopped or the launcher goes).
///
/// # Errors
/// Bad options, no image files, or a bus failure.
pub async fn run(args: &CameraArgs) -> Result<()> {
    if !(args.fps.is_finite() && args.fps > 0.0 && args.fps <= 1000.0) {
        bail!("--fps {}: must be in (0, 1000]", args.fps);
    }
    Keys::check_name(&args.camera).context("--camera")?;
    let mut files = Vec::new();
    for path in &args.images {
        if !path.exists() {
            bail!("--images {}: no such file or directory", path.display());
        }
        files.extend(files_of(path).with_context(|| format!("--images {}", path.display()))?);
    }
    if files.is_empty() {
        bail!("no image files (PNG, JPEG, PGM) in {:?}", args.images);
    }
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::Camera, &args.camera)
        .await
        .context("joining the bus")?;
    let publisher = node
        .publisher::<Frame>(keys.camera_image(&args.camera))
        .await?;
    node.set_field("images", serde_json::json!(files.len()));
    let mut every = tokio::time::interval(args.bus.period(args.fps));
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")?;
    let mut seq = 0u64;
    tracing::info!(camera = %args.camera, images = files.len(), "camera running");
    loop {
        for path in &files {
            tokio::select! {
                () = &mut gone => return Ok(()),
                _ = tokio::signal::ctrl_c() => return Ok(()),
                _ = term.recv() => return Ok(()),
                _ = every.tick() => {}
            }
            seq += 1;
            match frame_of(path, seq) {
                Ok(frame) => {
                    if let Err(e) = publisher.put(&frame).await {
                        node.set_error(format!("publish: {e}"));
                    } else {
                        node.count("frames");
                    }
                }
                Err(why) => {
                    node.count("bad_image");
                    node.set_error(why);
                }
            }
        }
        if !args.repeat {
            // Let the last frame leave before the session closes.
            tokio::time::sleep(Duration::from_millis(200)).await;
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_becomes_a_numbered_frame_and_a_bad_one_a_reason() {
        let dir = tempfile::tempdir().expect("dir");
        let png = dir.path().join("a.png");
        let grey = crate::images::Grey {
            width: 8,
            height: 4,
            pixels: (0..32).collect(),
        };
        grey.save_png(&png).expect("png");
        let f = frame_of(&png, 7).expect("frame");
        assert_eq!((f.seq, f.width, f.height), (7, 8, 4));
        assert_eq!(f.pixels, grey.pixels);
        assert!(f.stamp_us > 0);
        let broken = dir.path().join("b.png");
        std::fs::write(&broken, b"\x89PNG\r\n\x1a\nnot really").expect("write");
        let why = frame_of(&broken, 8).expect_err("corrupt");
        assert!(why.contains("b.png"), "{why}");
        // Wider than a frame may be: refused, not sent.
        let wide = dir.path().join("wide.pgm");
        let (w, h) = (2000usize, 1000usize);
        let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
        pgm.extend(std::iter::repeat_n(128u8, w * h));
        std::fs::write(&wide, pgm).expect("write");
        let why = frame_of(&wide, 9).expect_err("too large");
        assert!(why.contains("scale it down"), "{why}");
    }
}
