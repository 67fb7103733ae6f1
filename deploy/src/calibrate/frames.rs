//! Camera frames for calibration: a camera's `bgbg.Frame`s from the bus
//! (`<prefix>/camera/<camera>/image`), its tags detected in this process
//! (the AprilTag library, tag36h11, full resolution) and kept as corners
//! in the OpenCV pixel convention ([`TagCorners`]).

use std::time::Duration;

use anyhow::{bail, Context, Result};
use bus::{Frame, Node, Queue, TypedSubscriber};
use tag_filter::apriltag::{Detector, DetectorConfig, Family, GreyView};
use tag_filter::calibrate::TagCorners;

/// Detections whose decision margin is below this are left out (doubtful
/// decodes; the library's own examples use about 30 on real images).
pub const MIN_DECISION_MARGIN: f32 = 20.0;

/// One frame's detections.
#[derive(Debug, Clone, PartialEq)]
pub struct SeenFrame {
    /// The frame's capture stamp, µs since the epoch.
    pub stamp_us: u64,
    /// The head's angles at capture, rad, if the camera sits on one.
    pub pan_tilt: Option<[f64; 2]>,
    /// The tags found, without corrected bits and above the margin.
    pub tags: Vec<TagCorners>,
}

/// The detector calibration uses: every pixel (the tags are small), one
/// thread.
///
/// # Errors
/// The library refusing the family.
pub fn detector() -> Result<Detector> {
    Detector::new(
        &[Family::Tag36h11],
        DetectorConfig {
            quad_decimate: 1.0,
            ..DetectorConfig::default()
        },
    )
    .context("the AprilTag detector")
}

/// The tags in `frame`.
///
/// # Errors
/// A frame the detector cannot take (bad size).
pub fn detect(detector: &mut Detector, frame: &Frame) -> Result<SeenFrame> {
    let view = GreyView {
        width: frame.width as usize,
        height: frame.height as usize,
        pixels: &frame.pixels,
    };
    let tags = detector
        .detect(view)
        .context("detecting tags")?
        .into_iter()
        .filter(|d| d.hamming == 0 && d.decision_margin >= MIN_DECISION_MARGIN)
        .map(|d| TagCorners {
            id: d.id,
            corners_px: d.corners_cv(),
        })
        .collect();
    Ok(SeenFrame {
        stamp_us: frame.stamp_us,
        pan_tilt: frame.pan_tilt,
        tags,
    })
}

/// A camera's frames as they arrive.
pub struct FrameFeed {
    /// The camera's name.
    pub camera: String,
    key: String,
    frames: TypedSubscriber<Frame>,
    detector: Detector,
}

impl std::fmt::Debug for FrameFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameFeed")
            .field("camera", &self.camera)
            .field("key", &self.key)
            .finish_non_exhaustive()
    }
}

/// How long to wait for a camera's next frame before giving up.
pub const FRAME_WAIT: Duration = Duration::from_secs(20);

impl FrameFeed {
    /// Subscribe to `camera`'s frames.
    ///
    /// # Errors
    /// A bus failure.
    pub async fn open(node: &Node, camera: &str) -> Result<Self> {
        let key = node.keys().camera_image(camera);
        let frames = node
            .subscriber::<Frame>(key.clone(), Queue::Latest(1))
            .await
            .map_err(|e| anyhow::anyhow!("subscribe {key}: {e}"))?;
        Ok(Self {
            camera: camera.to_owned(),
            key,
            frames,
            detector: detector()?,
        })
    }

    /// The next frame captured after `after_us` (µs since the epoch), its
    /// tags detected.
    ///
    /// # Errors
    /// No such frame within [`FRAME_WAIT`]; a frame the detector refuses.
    pub async fn next_after(&mut self, after_us: u64) -> Result<SeenFrame> {
        let deadline = tokio::time::Instant::now() + FRAME_WAIT;
        loop {
            let Ok(frame) = tokio::time::timeout_at(deadline, self.frames.recv()).await else {
                bail!(
                    "no frame from camera `{}` on {} for {} s: is the cell's camera running \
                     (`bgbg launch --camera synthetic`, or `tag-filter camera`)?",
                    self.camera,
                    self.key,
                    FRAME_WAIT.as_secs()
                );
            };
            let Some(frame) = frame else {
                bail!("the bus closed");
            };
            if frame.stamp_us > after_us {
                return detect(&mut self.detector, &frame);
            }
        }
    }
}
