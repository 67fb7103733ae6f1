//! `tag-filter bench latency`: the time a camera frame takes inside the
//! tag-filter process, from the bytes of its `bgbg.Frame` to the bytes of
//! the `ComponentPoses` it publishes, by stage.
//!
//! Each frame goes the service's way ([`crate::service`]): decoded from its
//! bus message ([`bus::decode`]), handed with a world-state snapshot to
//! [`Perception::step`] (the service's own step: detection, tag and bundle
//! poses with the support prior, fusion, the α-β filter, staleness), and the
//! poses it returns encoded for publishing ([`bus::encode`]); the sum of
//! the three is the frame's total. The step's detection is timed apart, on
//! the same pixels and (when tracking) the same regions, by a detector with
//! the step's settings; the step's time less that is the pose, fusion and
//! filter stage. That is a difference of two times, so each is taken twice
//! per frame (a twin [`Perception`] fed the same input, the detection run
//! again) and the faster of each pair used: a preemption during one of them
//! is then counted in neither stage, though the total keeps it, as the
//! service would.
//!
//! The step detects with the run's worker threads
//! ([`crate::perception::Settings::threads`], `tag-filter --threads`), and
//! so does the detection timed apart.
//!
//! Inputs: renders of a scenario's table ([`scene_frames`]: its first camera
//! at the frame size asked for, the same pose and field of view, the parts
//! at their goals, each frame moved by up to 5 mm and 1°), and the AprilTag
//! C library's test photographs ([`photo_frames`]: scaled to cover the frame
//! and cropped to it, with a one-camera, one-tag scenario of their tag id;
//! uncalibrated, so their poses are timing only).

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use bus::{Frame, SnapshotComponent, WirePose, WorldSnapshot};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use world_state::Scenario;

use crate::apriltag::{Detection, Detector, DetectorConfig, Family, GreyView};
use crate::bundle::TagModel;
use crate::camera::Intrinsics;
use crate::images::{self, Grey};
use crate::perception::{Input, Perception, Settings};
use crate::render::{RenderOptions, Renderer, TableScene};
use crate::track::{detect_in, merge, tag_regions, Region, Schedule};

use super::quantile;

/// The scene rendered by default: the cell test's square, every part in
/// one camera's view (`tests/data/square-in-view.toml` of the source tree).
pub const DEFAULT_SCENARIO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/square-in-view.toml"
);

/// The photographs used by default: the AprilTag C library's test images,
/// as copied into `tag-filter/tests/data/apriltag` of the source tree.
pub const DEFAULT_PHOTOS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/apriltag");

/// Distinct frames rendered per scene and size; longer runs cycle through
/// them (each frame's parts are moved independently around their goals, so
/// a cycle is no different from new frames).
pub const RENDERED_FRAMES: usize = 50;

/// A wall-clock stamp for the first frame, µs.
const T0: u64 = 1_700_000_000_000_000;

/// A frame size, `WIDTHxHEIGHT` on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSize {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

impl FromStr for FrameSize {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || format!("`{s}`: a frame size is WIDTHxHEIGHT, e.g. 640x480");
        let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
        let width: u32 = w.trim().parse().map_err(|_| bad())?;
        let height: u32 = h.trim().parse().map_err(|_| bad())?;
        // A bus frame holds at most 1 MiB of pixels (bus::Frame).
        if width < 16 || height < 16 || u64::from(width) * u64::from(height) > 1 << 20 {
            return Err(format!(
                "`{s}`: sides of at least 16 pixels and at most 1 MiB of pixels (1280x800)"
            ));
        }
        Ok(Self { width, height })
    }
}

impl std::fmt::Display for FrameSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

/// What frames a run is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputKind {
    /// Renders of the scenario, every frame detected whole.
    Whole,
    /// Renders of the scenario, tracked as the cell runs tag-filter
    /// (`--track`): regions around the known parts' tags, the whole frame
    /// every `--full-frame-every` frames.
    Track,
    /// The AprilTag library's test photographs, detected whole.
    Photos,
}

impl InputKind {
    fn name(self) -> &'static str {
        match self {
            Self::Whole => "whole",
            Self::Track => "track",
            Self::Photos => "photos",
        }
    }
}

/// `tag-filter bench latency`'s options.
#[derive(Debug, Clone, clap::Args)]
pub struct LatencyArgs {
    /// Frame sizes (repeatable).
    #[arg(long = "size", default_values = ["640x480", "1280x720"])]
    pub sizes: Vec<FrameSize>,
    /// Detector worker threads (repeatable).
    #[arg(long = "threads", default_values_t = [1u16, 2])]
    pub threads: Vec<u16>,
    /// Detector decimation (repeatable): the cell runs tag-filter at 1, the
    /// service's default is 2.
    #[arg(long = "decimate", default_values_t = [1.0f32, 2.0])]
    pub decimate: Vec<f32>,
    /// Frames timed per run.
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    /// Inputs (repeatable).
    #[arg(long = "input", value_enum, default_values_t = [InputKind::Whole, InputKind::Track, InputKind::Photos])]
    pub inputs: Vec<InputKind>,
    /// Scenarios rendered (repeatable; default the source tree's
    /// `tests/data/square-in-view.toml`).
    #[arg(long = "scenario", default_value = DEFAULT_SCENARIO)]
    pub scenarios: Vec<PathBuf>,
    /// Directory of photographs (default the source tree's copy of the
    /// AprilTag library's test images).
    #[arg(long, default_value = DEFAULT_PHOTOS)]
    pub photos: PathBuf,
    /// With `--input track`: every how many frames the whole frame is read.
    #[arg(long, default_value_t = 5)]
    pub full_frame_every: u32,
    /// Seed of the parts' motion and the sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write the frames prepared for each input and size to this directory
    /// as PNG files (`<label>-<n>.png`), to look at what is timed.
    #[arg(long)]
    pub save_frames: Option<PathBuf>,
}

/// Frames ready to time and the scenario they are solved with.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// What they are, for the figures' heading.
    pub label: String,
    /// The scenario, with its one camera at the frames' size.
    pub scenario: Scenario,
    /// The frames, each with the parts' poses world-state reports with it
    /// (by component id).
    pub frames: Vec<(Grey, Vec<Isometry3<f64>>)>,
}

/// What to time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyConfig {
    /// Frames timed (cycling through the prepared ones).
    pub frames: usize,
    /// Detector worker threads.
    pub threads: u16,
    /// Detector decimation.
    pub decimate: f32,
    /// Track as the cell does (`--track`).
    pub track: bool,
    /// With `track`: every how many frames the whole frame is read.
    pub full_frame_every: u32,
}

/// Order statistics of one stage's times, ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    /// Values.
    pub n: usize,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl Stats {
    /// The statistics of `values` (nearest-rank quantiles; NaN for none).
    #[must_use]
    pub fn of(values: &[f64]) -> Self {
        #[allow(clippy::cast_precision_loss)]
        let mean = if values.is_empty() {
            f64::NAN
        } else {
            values.iter().sum::<f64>() / values.len() as f64
        };
        Self {
            n: values.len(),
            p50: quantile(values, 0.5),
            p90: quantile(values, 0.9),
            p99: quantile(values, 0.99),
            max: quantile(values, 1.0),
            mean,
        }
    }
}

/// The figures of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyResult {
    /// Frames timed.
    pub frames: usize,
    /// Of them read whole, and in regions (tracking), by the step's count.
    pub whole_frames: usize,
    /// See `whole_frames`.
    pub tracked_frames: usize,
    /// Tags the step kept, over all frames.
    pub tags_detected: usize,
    /// Frames after which poses were published.
    pub published: usize,
    /// Components in the last poses published.
    pub components: usize,
    /// Frames where the detection timed apart did not read what the step's
    /// did (whole against tracked, or fewer tags than the step kept), or
    /// the twin step's output differed: then the split between detection
    /// and the rest of the step is not to be trusted.
    pub disagreements: usize,
    /// Decoding the frame's bus message, ms.
    pub decode: Stats,
    /// Detection at the run's threads, ms.
    pub detect: Stats,
    /// The rest of the step: tag and bundle poses, fusion, filter,
    /// staleness (per frame the faster of the step and its twin, less the
    /// faster of two detections), ms.
    pub pose: Stats,
    /// Encoding the poses for publishing (frames that published), ms.
    pub encode: Stats,
    /// Frame message in to poses message out, ms: decoding, the step and
    /// encoding.
    pub total: Stats,
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Per component id: its tags, as the step knows them.
fn models_of(scenario: &Scenario) -> Vec<Vec<TagModel>> {
    let mut models = vec![Vec::new(); scenario.components.len()];
    for t in &scenario.perception.tags {
        if let Some(m) = models.get_mut(usize::from(t.component.0)) {
            m.push(TagModel {
                id: t.id,
                size: t.size,
                offset: t.offset,
            });
        }
    }
    models
}

/// `scenario` with only its first camera, at `size` (its pose and field of
/// view kept).
///
/// # Errors
/// A scenario without cameras, or with a calibration file (made for one
/// size).
fn one_camera_at(scenario: &Scenario, size: FrameSize) -> Result<Scenario> {
    let mut s = scenario.clone();
    s.perception.cameras.truncate(1);
    let Some(camera) = s.perception.cameras.first_mut() else {
        bail!("scenario {}: no camera", scenario.name);
    };
    if camera.intrinsics.is_some() {
        bail!(
            "scenario {}: camera {} has a calibration file, made for its own size; the bench renders ideal cameras at other sizes",
            scenario.name,
            camera.name
        );
    }
    camera.width = size.width;
    camera.height = size.height;
    Ok(s)
}

/// Renders of `scenario`'s table seen by its first camera at `size`:
/// `frames` distinct frames (at most [`RENDERED_FRAMES`]), every part at its
/// goal moved by up to 5 mm along the table and 1° of yaw, independently in
/// each frame, one sample a pixel with the renderer's blur and noise (as
/// the cell's synthetic camera).
///
/// # Errors
/// No camera, a calibration file, or bad tag ids.
pub fn scene_frames(
    scenario: &Scenario,
    label: &str,
    size: FrameSize,
    frames: usize,
    seed: u64,
) -> Result<Prepared> {
    let s = one_camera_at(scenario, size)?;
    let spec = &s.perception.cameras[0];
    let lens = Intrinsics::of_camera(spec).with_context(|| format!("camera {}", spec.name))?;
    let (camera_in_table, _) = spec.at(0.0);
    let renderer = Renderer::new(&lens, 1);
    let bitmaps = s
        .perception
        .tags
        .iter()
        .map(|t| Family::Tag36h11.bitmap(t.id))
        .collect::<Result<Vec<_>, _>>()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for k in 0..frames.clamp(1, RENDERED_FRAMES) {
        let poses: Vec<Isometry3<f64>> = s
            .components
            .iter()
            .map(|c| {
                let nudge = Isometry3::from_parts(
                    Translation3::new(
                        rng.random_range(-5e-3..5e-3),
                        rng.random_range(-5e-3..5e-3),
                        0.0,
                    ),
                    UnitQuaternion::from_axis_angle(
                        &Vector3::z_axis(),
                        rng.random_range(-1f64..1.0).to_radians(),
                    ),
                );
                nudge * c.goal
            })
            .collect();
        let scene = TableScene {
            parts: poses
                .iter()
                .zip(&s.components)
                .map(|(p, c)| (*p, c.size))
                .collect(),
            tags: s
                .perception
                .tags
                .iter()
                .zip(&bitmaps)
                .filter_map(|(t, b)| {
                    let pose = poses.get(usize::from(t.component.0))? * t.offset;
                    Some((b.clone(), t.size, pose))
                })
                .collect(),
            hands: Vec::new(),
        };
        let options = RenderOptions {
            seed: seed.wrapping_mul(1_000_003).wrapping_add(k as u64),
            ..RenderOptions::default()
        };
        out.push((
            renderer.render(&scene.quads(&camera_in_table), &options),
            poses,
        ));
    }
    Ok(Prepared {
        label: format!("{label} {size}"),
        scenario: s,
        frames: out,
    })
}

/// The scenario the photographs are solved with: one camera of `size`
/// (60°, 1 m above the table looking down) and one part carrying one tag of
/// `id`, 40 mm. The photographs have no calibration: what it solves is
/// timing only.
///
/// # Errors
/// A scenario the parser refuses (not for a valid size).
pub fn photo_scenario(size: FrameSize, id: u32) -> Result<Scenario> {
    let text = format!(
        r#"
[scenario]
name = "photographs"
steps = 1

[[perception.camera]]
name = "photo"
pose = [0.0, 0.0, 1.0, 180.0, 0.0, 0.0]
width = {w}
height = {h}
hfov_deg = 60.0

[[perception.tag]]
id = {id}
component = "cube"
offset = [0.0, 0.0, 0.025, 0.0]
size = 0.04

[[component]]
name = "cube"
kind = "pin"
size = [0.05, 0.05, 0.05]
goal = [0.0, 0.0, 0.025, 0.0]

[[arm]]
name = "left"
home = [-0.6, 0.0, 0.3, 0.0]
[arm.workspace]
min = [-1.6, -1.2, 0.0]
max = [1.6, 1.8, 0.6]
"#,
        w = size.width,
        h = size.height
    );
    Ok(Scenario::parse(&text, "the photographs' scenario")?)
}

/// `grey` scaled (bilinear) to cover `size` and cropped to it about its
/// centre.
fn cover(grey: &Grey, size: FrameSize) -> Result<Grey> {
    let (w, h) = (u32::try_from(grey.width)?, u32::try_from(grey.height)?);
    let Some(img) = image::GrayImage::from_raw(w, h, grey.pixels.clone()) else {
        bail!("{w}×{h} grey image with {} pixels", grey.pixels.len());
    };
    let scale = (f64::from(size.width) / f64::from(w)).max(f64::from(size.height) / f64::from(h));
    // Rounded up so the scaled image covers the frame.
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let (sw, sh) = (
        ((f64::from(w) * scale).ceil() as u32).max(size.width),
        ((f64::from(h) * scale).ceil() as u32).max(size.height),
    );
    let scaled = image::imageops::resize(&img, sw, sh, image::imageops::FilterType::Triangle);
    let cropped = image::imageops::crop_imm(
        &scaled,
        (sw - size.width) / 2,
        (sh - size.height) / 2,
        size.width,
        size.height,
    )
    .to_image();
    Ok(Grey {
        width: size.width as usize,
        height: size.height as usize,
        pixels: cropped.into_raw(),
    })
}

/// The pixel box of a detection, grown by a quarter of its extent each
/// side, within a `width × height` frame.
fn grown_box(d: &Detection, width: usize, height: usize) -> Region {
    let xs = d.corners.map(|c| c[0]);
    let ys = d.corners.map(|c| c[1]);
    let (x0, x1) = (
        xs.iter().copied().fold(f64::INFINITY, f64::min),
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let (y0, y1) = (
        ys.iter().copied().fold(f64::INFINITY, f64::min),
        ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let (gx, gy) = ((x1 - x0) / 4.0 + 2.0, (y1 - y0) / 4.0 + 2.0);
    #[allow(clippy::cast_precision_loss)]
    let (w, h) = (width as f64, height as f64);
    // Clamped to the frame, so the casts are exact.
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    Region {
        x0: (x0 - gx).floor().clamp(0.0, w) as usize,
        y0: (y0 - gy).floor().clamp(0.0, h) as usize,
        x1: (x1 + gx).ceil().clamp(0.0, w) as usize,
        y1: (y1 + gy).ceil().clamp(0.0, h) as usize,
    }
}

fn area(d: &Detection) -> f64 {
    let c = &d.corners;
    (0..4)
        .map(|i| {
            let (a, b) = (c[i], c[(i + 1) % 4]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        .abs()
        / 2.0
}

/// All the tags of a photograph but its largest painted over with the grey
/// of the photograph's mean: the library's photographs show one id many
/// times, and the step rejects an id seen twice in a frame (a tag id names
/// one physical tag), so with them all it would publish nothing. Returns
/// the id kept, if any tag was found.
///
/// # Errors
/// A detector failure.
fn keep_largest_tag(grey: &mut Grey, detector: &mut Detector) -> Result<Option<u32>> {
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss
    )]
    let fill = (grey.pixels.iter().map(|p| u64::from(*p)).sum::<u64>()
        / grey.pixels.len().max(1) as u64) as u8;
    let mut kept = None;
    for _ in 0..4 {
        let found = detector.detect(grey.view())?;
        let Some(largest) = found
            .iter()
            .copied()
            .max_by(|a, b| area(a).total_cmp(&area(b)))
        else {
            return Ok(kept);
        };
        kept = Some(largest.id);
        if found.len() == 1 {
            return Ok(kept);
        }
        let keep = grown_box(&largest, grey.width, grey.height);
        for d in found.iter().filter(|d| **d != largest) {
            let r = grown_box(d, grey.width, grey.height);
            for y in r.y0..r.y1 {
                for x in r.x0..r.x1 {
                    let inside_kept = x >= keep.x0 && x < keep.x1 && y >= keep.y0 && y < keep.y1;
                    if !inside_kept {
                        grey.pixels[y * grey.width + x] = fill;
                    }
                }
            }
        }
    }
    Ok(kept)
}

/// The photographs of `dir` scaled to cover `size` and cropped to it, all
/// but the largest tag of each painted over with the photograph's mean grey, with
/// [`photo_scenario`] for the id kept (that of the first photograph in name
/// order; photographs whose kept tag has another id are left out).
///
/// # Errors
/// No readable photograph, or none with a tag.
pub fn photo_frames(dir: &Path, size: FrameSize) -> Result<Prepared> {
    let files = images::files_of(dir)?;
    if files.is_empty() {
        bail!("{}: no image files", dir.display());
    }
    let mut detector = Detector::new(
        &[Family::Tag36h11],
        DetectorConfig {
            quad_decimate: 1.0,
            ..DetectorConfig::default()
        },
    )?;
    let mut frames = Vec::new();
    let mut id = None;
    for file in &files {
        let mut grey = cover(&images::load(file)?, size)?;
        let Some(kept) = keep_largest_tag(&mut grey, &mut detector)? else {
            continue;
        };
        if *id.get_or_insert(kept) == kept {
            frames.push((grey, vec![Isometry3::translation(0.0, 0.0, 0.025)]));
        }
    }
    let Some(id) = id else {
        bail!(
            "{}: no tag36h11 tag in any photograph at {size}",
            dir.display()
        );
    };
    Ok(Prepared {
        label: format!("photographs {size}"),
        scenario: photo_scenario(size, id)?,
        frames,
    })
}

/// What world-state says with a frame: every part where `poses` put it,
/// no hand holding any (so the step solves each on its support, as in a
/// cell between carries).
fn snapshot(
    scenario: &Scenario,
    poses: &[Isometry3<f64>],
    seq: u64,
    stamp_us: u64,
) -> WorldSnapshot {
    WorldSnapshot {
        seq,
        stamp_us,
        components: scenario
            .components
            .iter()
            .zip(poses)
            .map(|(c, p)| SnapshotComponent {
                id: c.id.0,
                pose: WirePose::from_isometry(p),
                goal: WirePose::from_isometry(&c.goal),
                goal_loss: 0.0,
                placed: false,
                held_by: None,
                stale: false,
            })
            .collect(),
    }
}

/// Time `config.frames` frames of `prepared` through the service's path.
///
/// # Errors
/// Bad settings, a detector or codec failure, or a step that reports an
/// error (the bench's inputs should give none).
pub fn latency(prepared: &Prepared, config: &LatencyConfig) -> Result<LatencyResult> {
    let scenario = &prepared.scenario;
    if prepared.frames.is_empty() || config.frames == 0 {
        bail!("{}: no frames to time", prepared.label);
    }
    if config.threads == 0 {
        bail!("--threads 0: at least one");
    }
    let Some(spec) = scenario.perception.cameras.first() else {
        bail!("{}: no camera", prepared.label);
    };
    let camera = spec.name.clone();
    let (camera_in_table, pan_tilt) = spec.at(0.0);
    let settings = Settings {
        decimate: config.decimate,
        threads: config.threads,
        track: config.track,
        full_frame_every: config.full_frame_every,
        ..Settings::default()
    };
    let lenses = crate::service::intrinsics(scenario)?;
    let lens = lenses[0].clone();
    let mut perception = Perception::new(scenario.clone(), lenses.clone(), settings)?;
    let mut twin = Perception::new(scenario.clone(), lenses, settings)?;
    // The step's detector (Perception::new's settings), and one at the
    // run's threads.
    let step_detector = DetectorConfig {
        quad_decimate: config.decimate,
        threads: config.threads,
        ..DetectorConfig::default()
    };
    let mut one = Detector::new(&[Family::Tag36h11], step_detector)?;
    let models = models_of(scenario);
    let mut schedule = Schedule::new(settings.full_frame_every);
    let period_us = (settings.frame_period_s * 1e6).round();
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let period_us = period_us as u64;
    let mut known: Vec<Option<Isometry3<f64>>> = vec![None; models.len()];
    let mut times: [Vec<f64>; 5] = Default::default();
    let [decode, detect, pose, encode, total] = &mut times;
    let mut r = LatencyResult {
        frames: config.frames,
        whole_frames: 0,
        tracked_frames: 0,
        tags_detected: 0,
        published: 0,
        components: 0,
        disagreements: 0,
        decode: Stats::of(&[]),
        detect: Stats::of(&[]),
        pose: Stats::of(&[]),
        encode: Stats::of(&[]),
        total: Stats::of(&[]),
    };
    for k in 0..config.frames {
        let (image, poses) = &prepared.frames[k % prepared.frames.len()];
        let seq = k as u64 + 1;
        let stamp_us = T0 + seq * period_us;
        let message = bus::encode(&Frame {
            seq,
            stamp_us,
            width: u32::try_from(image.width)?,
            height: u32::try_from(image.height)?,
            pan_tilt,
            pixels: image.pixels.clone(),
        })?;
        let input_snapshot = snapshot(scenario, poses, seq, stamp_us);

        let t = Instant::now();
        let frame: Frame = bus::decode(&message)?;
        let decode_ms = ms_since(t);

        // What the step will read: the whole frame, or the regions around
        // the known parts' tags (tracking, as `Perception::step` finds them).
        let regions: Option<Vec<Region>> = if config.track {
            let unknown = models
                .iter()
                .zip(&known)
                .any(|(m, p)| !m.is_empty() && p.is_none());
            if schedule.whole(&camera, unknown) {
                None
            } else {
                let around: Vec<Region> = models
                    .iter()
                    .zip(&known)
                    .filter_map(|(m, p)| Some((m, (*p)?)))
                    .flat_map(|(m, p)| {
                        tag_regions(&lens, &camera_in_table, &p, m, settings.track_margin)
                    })
                    .collect();
                Some(merge(&around, image.width, image.height))
            }
        } else {
            None
        };
        let view = GreyView {
            width: image.width,
            height: image.height,
            pixels: &image.pixels,
        };
        let detect_with = |d: &mut Detector| -> Result<(usize, f64)> {
            let t = Instant::now();
            let found = match &regions {
                None => d.detect(view)?,
                Some(regions) => detect_in(d, view, regions)?,
            };
            Ok((found.len(), ms_since(t)))
        };
        // The step as the service runs it (timed into the total), then its
        // twin's on the same input, and the detection timed apart twice: the
        // split into detection and the rest takes each one's faster time, so
        // that a preemption during one of them is not counted as either.
        let input = Input {
            snapshots: vec![input_snapshot],
            frames: vec![(camera.clone(), frame)],
            ..Input::default()
        };
        let again = input.clone();
        let (found, detect_a) = detect_with(&mut one)?;
        let t = Instant::now();
        let out = perception.step(input, || stamp_us);
        let step_a = ms_since(t);
        let (_, detect_b) = detect_with(&mut one)?;
        let t = Instant::now();
        let twin_out = twin.step(again, || stamp_us);
        let step_b = ms_since(t);
        let detect_ms = detect_a;
        if let Some(e) = out.errors.first() {
            bail!("{}: frame {seq}: the step says: {e}", prepared.label);
        }
        let rest_ms = step_a.min(step_b) - detect_a.min(detect_b);

        let mut encode_ms = 0.0;
        if let Some(poses) = &out.poses {
            let t = Instant::now();
            let bytes = bus::encode(poses)?;
            encode_ms = ms_since(t);
            std::hint::black_box(bytes);
            encode.push(encode_ms);
            r.published += 1;
            r.components = poses.components.len();
            for c in &poses.components {
                if let Some(slot) = known.get_mut(usize::from(c.id)) {
                    *slot = c.pose.to_isometry("pose").ok();
                }
            }
        }

        // The detection timed apart read what the step read, and the twin
        // did what the step did.
        let whole = out.count("whole_frames") > 0 || !config.track;
        if whole != regions.is_none()
            || found < usize::try_from(out.count("tags_detected")).unwrap_or(usize::MAX)
            || twin_out != out
        {
            r.disagreements += 1;
        }
        if config.track {
            r.whole_frames += usize::from(out.count("whole_frames") > 0);
            r.tracked_frames += usize::from(out.count("tracked_frames") > 0);
        } else {
            r.whole_frames += 1;
        }
        r.tags_detected += usize::try_from(out.count("tags_detected")).unwrap_or(usize::MAX);
        decode.push(decode_ms);
        detect.push(detect_ms);
        pose.push(rest_ms);
        total.push(decode_ms + step_a + encode_ms);
    }
    let [decode, detect, pose, encode, total] = &times;
    r.decode = Stats::of(decode);
    r.detect = Stats::of(detect);
    r.pose = Stats::of(pose);
    r.encode = Stats::of(encode);
    r.total = Stats::of(total);
    Ok(r)
}

/// The 1-minute load average (`/proc/loadavg`), if the system says.
#[must_use]
pub fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn load_text(load: Option<f64>) -> String {
    load.map_or_else(|| "?".to_owned(), |l| format!("{l:.2}"))
}

/// Print a run's figures.
pub fn print(
    prepared: &Prepared,
    input: InputKind,
    config: &LatencyConfig,
    r: &LatencyResult,
    load: (Option<f64>, Option<f64>),
) {
    #[allow(clippy::cast_precision_loss)]
    let per_frame = r.tags_detected as f64 / r.frames.max(1) as f64;
    println!(
        "{} {}, decimate {}, threads {}: {} frames ({} whole, {} tracked), {per_frame:.1} tags a frame, poses published after {} frames ({} components); load {} -> {}{}",
        prepared.label,
        input.name(),
        config.decimate,
        config.threads,
        r.frames,
        r.whole_frames,
        r.tracked_frames,
        r.published,
        r.components,
        load_text(load.0),
        load_text(load.1),
        if r.disagreements > 0 {
            format!("; {} frames where the detection timed apart disagreed with the step's", r.disagreements)
        } else {
            String::new()
        }
    );
    println!(
        "  {:<40} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "ms", "p50", "p90", "p99", "max", "mean"
    );
    let detect = format!(
        "detect ({} thread{})",
        config.threads,
        if config.threads == 1 { "" } else { "s" }
    );
    let total = "total";
    for (name, s) in [
        ("decode frame", &r.decode),
        (detect.as_str(), &r.detect),
        ("pose + fusion + filter (step - detect)", &r.pose),
        ("encode poses", &r.encode),
        (total, &r.total),
    ] {
        println!(
            "  {name:<40} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3}",
            s.p50, s.p90, s.p99, s.max, s.mean
        );
    }
}

/// Write `prepared`'s frames into `dir` as `<label>-<n>.png` (spaces as
/// dashes).
fn save(prepared: &Prepared, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let stem = prepared.label.replace(' ', "-");
    for (i, (grey, _)) in prepared.frames.iter().enumerate() {
        grey.save_png(&dir.join(format!("{stem}-{i:02}.png")))?;
    }
    Ok(())
}

/// Run every input, size, decimation and thread count asked for, and print.
///
/// # Errors
/// Bad options, an unreadable scenario or photograph, or a failed run.
pub fn run(args: &LatencyArgs) -> Result<()> {
    if args.frames == 0 {
        bail!("--frames 0: at least one");
    }
    if let Some(t) = args.threads.iter().find(|t| **t == 0) {
        bail!("--threads {t}: at least one");
    }
    if let Some(d) = args
        .decimate
        .iter()
        .find(|d| !(d.is_finite() && **d >= 1.0))
    {
        bail!("--decimate {d}: at least 1 (1 = full resolution)");
    }
    let scenarios = args
        .scenarios
        .iter()
        .map(|p| {
            let label = p.file_name().map_or_else(
                || p.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            Ok((label, Scenario::load(p)?))
        })
        .collect::<Result<Vec<_>>>()?;
    println!(
        "tag-filter bench latency: {} frames a run; {} cores; load {}",
        args.frames,
        std::thread::available_parallelism().map_or(0, std::num::NonZero::get),
        load_text(load_average())
    );
    for &input in &args.inputs {
        for &size in &args.sizes {
            let prepared: Vec<Prepared> = match input {
                InputKind::Photos => vec![photo_frames(&args.photos, size)?],
                InputKind::Whole | InputKind::Track => scenarios
                    .iter()
                    .map(|(label, s)| scene_frames(s, label, size, args.frames, args.seed))
                    .collect::<Result<_>>()?,
            };
            for p in &prepared {
                if let Some(dir) = &args.save_frames {
                    save(p, dir)?;
                }
                for &decimate in &args.decimate {
                    for &threads in &args.threads {
                        let config = LatencyConfig {
                            frames: args.frames,
                            threads,
                            decimate,
                            track: input == InputKind::Track,
                            full_frame_every: args.full_frame_every,
                        };
                        let before = load_average();
                        let r = latency(p, &config)?;
                        print(p, input, &config, &r, (before, load_average()));
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A block with one 64 mm tag under a 320×240 camera 0.6 m above it.
    const TINY: &str = r#"
[scenario]
name = "tiny"
steps = 1

[[perception.camera]]
name = "top"
pose = [0.0, 0.0, 0.6, 180.0, 0.0, 0.0]
width = 320
height = 240
hfov_deg = 60.0

[[component]]
name = "block"
kind = "pin"
size = [0.08, 0.08, 0.04]
goal = [0.02, -0.01, 0.02, 17.0]

[[arm]]
name = "left"
home = [-0.6, 0.0, 0.3, 0.0]
[arm.workspace]
min = [-1.6, -1.2, 0.0]
max = [1.6, 1.8, 0.6]
"#;

    fn well_formed(s: &Stats, n: usize) {
        assert_eq!(s.n, n);
        assert!(s.p50.is_finite() && s.p50 >= 0.0, "{s:?}");
        assert!(s.p50 <= s.p90 && s.p90 <= s.p99 && s.p99 <= s.max, "{s:?}");
    }

    #[test]
    fn the_latency_bench_runs_tiny_renders_whole_and_tracked_and_gives_ordered_figures() {
        let s = Scenario::parse(TINY, "tiny").expect("scenario");
        let size = FrameSize {
            width: 320,
            height: 240,
        };
        let prepared = scene_frames(&s, "tiny", size, 4, 1).expect("frames");
        assert_eq!(prepared.frames.len(), 4);
        for (track, threads) in [(false, 1), (true, 2)] {
            let config = LatencyConfig {
                frames: 6,
                threads,
                decimate: 1.0,
                track,
                full_frame_every: 3,
            };
            let r = latency(&prepared, &config).expect("latency");
            assert_eq!(r.frames, 6);
            assert_eq!(r.whole_frames + r.tracked_frames, 6, "{r:?}");
            // Tracking: the first frame and every third whole.
            let expected_tracked = if track { 4 } else { 0 };
            assert_eq!(r.tracked_frames, expected_tracked, "{r:?}");
            assert_eq!(r.tags_detected, 6, "the block's tag in every frame");
            assert_eq!((r.published, r.components), (6, 1));
            assert_eq!(r.disagreements, 0, "{r:?}");
            for stage in [&r.decode, &r.detect, &r.encode, &r.total] {
                well_formed(stage, 6);
            }
            // The step less its detection: a difference of two times, so
            // only its count and order are certain.
            assert_eq!(r.pose.n, 6);
            assert!(r.pose.p50 <= r.pose.p99, "{:?}", r.pose);
        }
    }

    #[test]
    fn the_photographs_are_fitted_to_the_frame_and_keep_one_tag_each_which_the_step_solves() {
        let size = FrameSize {
            width: 640,
            height: 480,
        };
        let prepared = photo_frames(Path::new(DEFAULT_PHOTOS), size).expect("photographs");
        assert_eq!(prepared.frames.len(), 3, "the library's three photographs");
        for (grey, _) in &prepared.frames {
            assert_eq!((grey.width, grey.height), (640, 480));
        }
        let r = latency(
            &prepared,
            &LatencyConfig {
                frames: 3,
                threads: 1,
                decimate: 1.0,
                track: false,
                full_frame_every: 5,
            },
        )
        .expect("latency");
        assert_eq!((r.whole_frames, r.tracked_frames), (3, 0));
        assert_eq!(r.tags_detected, 3, "one tag kept in each: {r:?}");
        assert_eq!((r.published, r.components, r.disagreements), (3, 1, 0));
        for stage in [&r.decode, &r.detect, &r.encode, &r.total] {
            well_formed(stage, 3);
        }
    }

    #[test]
    fn frame_sizes_parse_and_bad_ones_say_what_a_size_is() {
        let size: FrameSize = "1280x720".parse().expect("size");
        assert_eq!((size.width, size.height), (1280, 720));
        assert_eq!(size.to_string(), "1280x720");
        for bad in ["640", "640x", "x480", "0x480", "4000x4000", "-1x2"] {
            let e = bad.parse::<FrameSize>().expect_err(bad);
            assert!(e.contains(bad), "{e}");
        }
    }
}
