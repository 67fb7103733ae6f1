//! The tag filter's step: from what reached it (camera frames with their
//! head angles, raw detections, world-state's snapshots) to the component
//! poses it publishes and its status, as one synchronous function of plain
//! data, no bus and no clock of its own ([`Perception::step`]).
//! [`crate::service`] only moves messages between the bus and the step.
//!
//! A step, in order:
//! 1. raw detections (`<prefix>/camera/<camera>/detections`): each tag's
//!    pose in its camera, through the camera's extrinsics and the tag's
//!    offset, becomes an estimate of its component's pose in the table
//!    frame ([`crate::fusion::component_from_tag`]);
//! 2. world-state's snapshots: which parts a hand holds, and where
//!    ([`crate::rest::Holds`]);
//! 3. camera frames, the newest of each camera (older ones are counted as
//!    dropped): the camera's pose at the frame's head angles
//!    ([`crate::camera::frame_camera_pose`]), the tags in the frame (all of
//!    it, or with tracking the regions where known components' tags should
//!    be, [`crate::track`]), each component's pose from all its visible tags
//!    ([`crate::bundle::estimate`]) with the support prior for a resting part
//!    ([`crate::rest::support_prior`]);
//! 4. per frame and component: the consistent estimates fused
//!    ([`crate::fusion::fuse`]) and fed to the component's α-β filter
//!    ([`crate::filter`]), at the gains for the camera's own measured frame
//!    interval, weighted by the estimates' fit and behind the outlier gate;
//!    estimates that fit poorly or are ambiguous are refused first
//!    ([`crate::fusion::judge`]), and in a frame tags below the decision
//!    margin floor and tags of a bundle that disagree with the others
//!    ([`crate::bundle::Consensus`]) are left out (docs/perception.md,
//!    "Estimates that know when they are wrong");
//! 5. every component seen so far, filtered, flagged stale when not seen for
//!    the staleness limit.

use std::collections::{BTreeMap, HashMap};

use bus::{ComponentPose, ComponentPoses, Detections, Frame, WirePose, WorldSnapshot};
use nalgebra::Isometry3;
use world_state::{CameraSpec, ComponentId, Scenario};

use crate::apriltag::{DetectError, Detector, DetectorConfig, Family, GreyView};
use crate::bundle::{estimate_with, BundleError, Consensus, Rules, TablePrior, TagModel};
use crate::camera::{frame_camera_pose, Intrinsics};
use crate::detect::reject_duplicates;
use crate::filter::{AlphaBeta, Gains, Gate, Update};
use crate::fusion::{component_from_tag, fuse, judge, Consistency, Fit, FitLimits, Verdict};
use crate::pose::{Choice, Chosen};
use crate::rest::{support_prior, Holds};
use crate::track::{detect_in, merge, tag_regions, Schedule};

/// How the filter works: the `tag-filter` flags, checked
/// ([`Settings::validate`]); [`crate::service::Args::settings`] builds them
/// from the command line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Largest disagreement of a tag with its component's consensus, m
    /// (`--max-position-error`).
    pub max_position_error: f64,
    /// Largest angular disagreement, degrees (`--max-angle-error-deg`).
    pub max_angle_error_deg: f64,
    /// Detector decimation for camera frames, ≥ 1 (`--decimate`).
    pub decimate: f32,
    /// The AprilTag library's worker threads, 1 to 64 (`--threads`).
    /// Measured here, two threads did not pay on two loaded cores
    /// (`docs/benchmarks.md`, "Perception latency").
    pub threads: u16,
    /// Detect only around the tags of components whose pose is known, and
    /// in whole frames now and then (`--track`).
    pub track: bool,
    /// With `track`: every how many frames of a camera the whole frame is
    /// read (`--full-frame-every`; 0 is taken as 1).
    pub full_frame_every: u32,
    /// With `track`: how far a resting part may have moved since its last
    /// estimate and still be found in its region, m (`--track-margin`).
    pub track_margin: f64,
    /// With `track`: the same for a carried part, from world-state's pose of
    /// it, m (`--held-margin`).
    pub held_margin: f64,
    /// The nominal period of a camera's frames the filter's gains are meant
    /// for, s of wall-clock time (the scenario's camera rate at the cell's
    /// speed), until a camera's own interval has been measured from its
    /// stamps.
    pub frame_period_s: f64,
    /// Tags detected in a frame with a lower decision margin are left out
    /// (`--min-decision-margin`).
    pub min_decision_margin: f64,
    /// Estimates whose RMS reprojection error is larger are refused, pixels
    /// (`--max-reprojection-px`).
    pub max_reprojection_px: f64,
    /// Estimates at least this ambiguous are refused when nothing but the
    /// fit chose their planar solution (`--max-ambiguity`).
    pub max_ambiguity: f64,
    /// A bundle's tags whose centres' distance differs from the model's by
    /// more are dropped before the joint solve, m
    /// (`--bundle-max-distance-error`).
    pub bundle_max_distance_error: f64,
    /// The same for the angle between tags' rotations of their component,
    /// degrees (`--bundle-max-angle-error-deg`).
    pub bundle_max_angle_error_deg: f64,
    /// The filter's outlier gate on position, m (`--gate-position`).
    pub gate_position: f64,
    /// The gate on yaw, degrees (`--gate-yaw-deg`).
    pub gate_yaw_deg: f64,
    /// Gate rejections in a row after which a component's filter starts
    /// again at the measurement; 0 (the default): no gate
    /// (`--gate-reinit-after`).
    pub gate_reinit_after: u32,
}

impl Default for Settings {
    /// The flags' defaults, at 30 frames a second.
    fn default() -> Self {
        Self {
            max_position_error: 0.02,
            max_angle_error_deg: 5.0,
            decimate: 2.0,
            threads: 1,
            track: false,
            full_frame_every: 5,
            track_margin: 0.03,
            held_margin: 0.12,
            frame_period_s: 1.0 / 30.0,
            min_decision_margin: MIN_DECISION_MARGIN,
            max_reprojection_px: FitLimits::default().max_reprojection_px,
            max_ambiguity: FitLimits::default().max_ambiguity,
            bundle_max_distance_error: Consensus::default().max_distance_error,
            bundle_max_angle_error_deg: Consensus::default().max_angle_error.to_degrees(),
            gate_position: Gate::default().max_position,
            gate_yaw_deg: Gate::default().max_yaw.to_degrees(),
            // Off by default: in the pixel cell test it refused 178 poses and
            // re-initialised 56 times in 120 s (parts pushed, settling after a
            // release), and that run placed 3 of 8 (docs/perception.md).
            gate_reinit_after: 0,
        }
    }
}

/// The default decision-margin floor (`--min-decision-margin`): the C
/// library's margin is the mean distance of the decoded bits' grey from the
/// threshold (grey levels); the tags of the renders and photographs
/// measured in docs/perception.md decode far above it, a false decode of
/// texture is near 0.
pub const MIN_DECISION_MARGIN: f64 = 10.0;

/// Why the filter cannot start: a bad flag, a camera or the detector.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// A flag out of range.
    #[error("--{flag}: {value} {why}")]
    Flag {
        /// The flag, without its dashes.
        flag: &'static str,
        /// Its value.
        value: String,
        /// What it should be.
        why: &'static str,
    },
    /// A camera of the scenario without usable intrinsics.
    #[error("camera {camera}")]
    Camera {
        /// Its name.
        camera: String,
        /// What is wrong.
        #[source]
        source: crate::camera::CameraError,
    },
    /// Intrinsics given for another number of cameras than the scenario's.
    #[error("intrinsics for {given} cameras, but the scenario has {cameras}")]
    Cameras {
        /// Intrinsics given.
        given: usize,
        /// Cameras of the scenario.
        cameras: usize,
    },
    /// A frame period that is not a positive number of seconds.
    #[error("a frame period of {0} s")]
    FramePeriod(f64),
    /// The detector refused its settings.
    #[error(transparent)]
    Detector(#[from] DetectError),
}

impl Settings {
    /// Check every value.
    ///
    /// # Errors
    /// [`SettingsError::Flag`], naming the first flag out of range.
    pub fn validate(&self) -> Result<(), SettingsError> {
        let flag = |flag, value: &dyn std::fmt::Display, why| SettingsError::Flag {
            flag,
            value: value.to_string(),
            why,
        };
        for (name, value) in [
            ("track-margin", self.track_margin),
            ("held-margin", self.held_margin),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(flag(name, &value, "is not a distance in metres"));
            }
        }
        if !(self.max_position_error.is_finite() && self.max_position_error >= 0.0) {
            return Err(flag(
                "max-position-error",
                &self.max_position_error,
                "is not a distance in metres",
            ));
        }
        if !(self.max_angle_error_deg.is_finite() && self.max_angle_error_deg >= 0.0) {
            return Err(flag(
                "max-angle-error-deg",
                &self.max_angle_error_deg,
                "is not an angle in degrees (≥ 0)",
            ));
        }
        if !(self.decimate.is_finite() && self.decimate >= 1.0) {
            return Err(flag(
                "decimate",
                &self.decimate,
                "is not a decimation (≥ 1, 1 = full resolution)",
            ));
        }
        if !(1..=64).contains(&self.threads) {
            return Err(flag(
                "threads",
                &self.threads,
                "is not a worker thread count (1 to 64)",
            ));
        }
        for (name, value, why) in [
            (
                "min-decision-margin",
                self.min_decision_margin,
                "is not a decision margin (≥ 0)",
            ),
            (
                "max-reprojection-px",
                self.max_reprojection_px,
                "is not an error in pixels (≥ 0)",
            ),
            (
                "bundle-max-distance-error",
                self.bundle_max_distance_error,
                "is not a distance in metres",
            ),
            (
                "bundle-max-angle-error-deg",
                self.bundle_max_angle_error_deg,
                "is not an angle in degrees (≥ 0)",
            ),
            (
                "gate-position",
                self.gate_position,
                "is not a distance in metres",
            ),
            (
                "gate-yaw-deg",
                self.gate_yaw_deg,
                "is not an angle in degrees (≥ 0)",
            ),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(flag(name, &value, why));
            }
        }
        if !(self.max_ambiguity.is_finite() && (0.0..=1.0).contains(&self.max_ambiguity)) {
            return Err(flag(
                "max-ambiguity",
                &self.max_ambiguity,
                "is not an ambiguity ratio (0 to 1)",
            ));
        }
        if !(self.frame_period_s.is_finite() && self.frame_period_s > 0.0) {
            // From the scenario's camera rate and `--speed`, both checked
            // where they are read: not reached from the command line.
            return Err(SettingsError::FramePeriod(self.frame_period_s));
        }
        Ok(())
    }
}

/// What reached the filter since the last step, in arrival order per kind.
#[derive(Debug, Clone, Default)]
pub struct Input {
    /// Raw detections, each with the name of the camera it came from.
    pub detections: Vec<(String, Detections)>,
    /// World-state's snapshots.
    pub snapshots: Vec<WorldSnapshot>,
    /// Camera frames (with their head angles), each with its camera's name;
    /// only the newest of each camera is detected.
    pub frames: Vec<(String, Frame)>,
}

impl Input {
    /// Nothing arrived.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.detections.is_empty() && self.snapshots.is_empty() && self.frames.is_empty()
    }
}

/// What a step produced: the poses to publish and its status.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Output {
    /// Every component seen so far, filtered, for `<prefix>/tags/components`
    /// (`None` while none has been).
    pub poses: Option<ComponentPoses>,
    /// Events of this step, to add to the status counters by name:
    /// `unknown_camera`, `unknown_tag`, `dropped_frames`, `no_head_angles`,
    /// `bad_frames` (a frame whose size is not its camera's, or whose pixels
    /// are not its size), `whole_frames`, `tracked_frames`,
    /// `duplicated_tag`, `frames_detected`, `tags_detected`,
    /// `resting_estimates`, `unsolved_component`, `rejected_tag`, and the
    /// estimates refused for their quality: `below_decision_margin` (tags
    /// of a frame), `rejected_poor_fit`, `rejected_ambiguous`,
    /// `bundle_tags_dropped` (tags of a bundle disagreeing with the others),
    /// `gate_rejections` and `gate_reinitialised` (the filter's outlier
    /// gate).
    pub counts: BTreeMap<&'static str, u64>,
    /// Errors of this step, oldest first (the status keeps the last).
    pub errors: Vec<String>,
}

impl Output {
    /// This step's count of `counter` (0 if none).
    #[must_use]
    pub fn count(&self, counter: &str) -> u64 {
        self.counts.get(counter).copied().unwrap_or(0)
    }

    /// The status fields of the poses published, if any:
    /// `stale_components` and `perceived_components`.
    #[must_use]
    pub fn fields(&self) -> Vec<(&'static str, serde_json::Value)> {
        self.poses.as_ref().map_or_else(Vec::new, |p| {
            let stale = p.components.iter().filter(|c| c.stale).count();
            vec![
                ("stale_components", serde_json::json!(stale)),
                (
                    "perceived_components",
                    serde_json::json!(p.components.len()),
                ),
            ]
        })
    }

    fn add(&mut self, counter: &'static str, n: usize) {
        if n > 0 {
            *self.counts.entry(counter).or_default() += n as u64;
        }
    }

    fn error(&mut self, message: String) {
        self.errors.push(message);
    }
}

/// A camera of the scenario, as the filter uses it.
#[derive(Debug, Clone)]
struct Camera {
    spec: CameraSpec,
    intrinsics: Intrinsics,
}

/// One estimate of a component's pose: the pose, its weight among the
/// frame's estimates of the component, and its quality weight ∈ (0, 1]
/// ([`judge`]) for the filter.
#[derive(Debug, Clone, Copy)]
struct Measured {
    pose: Isometry3<f64>,
    weight: f64,
    quality: f64,
}

/// One frame's estimates of each component's pose.
type Estimates = BTreeMap<ComponentId, Vec<Measured>>;

/// The tag filter: its settings, the scenario's cameras and tags, and what
/// it has perceived so far.
#[derive(Debug)]
pub struct Perception {
    settings: Settings,
    scenario: Scenario,
    cameras: HashMap<String, Camera>,
    /// Per component id: its tags, as the bundle solver wants them.
    models: Vec<Vec<TagModel>>,
    /// Per tag id: its component and its pose in the component.
    tags: HashMap<u32, (ComponentId, Isometry3<f64>)>,
    limits: Consistency,
    gains: Gains,
    fit: FitLimits,
    rules: Rules,
    gate: Option<Gate>,
    stale_us: u64,
    detector: Detector,
    holds: Holds,
    schedule: Schedule,
    /// Per camera: its last frame's (or detections') stamp and its smoothed
    /// interval, µs.
    frame_interval_us: HashMap<String, (u64, f64)>,
    /// Per camera: the highest frame number seen.
    last_frame: HashMap<String, u64>,
    /// Per component id: the camera whose frame saw it last (`None`: raw
    /// detections).
    seen_by: Vec<Option<String>>,
    /// Per component id: its filter and the stamp it was last seen at, µs.
    filters: Vec<Option<(AlphaBeta, u64)>>,
    /// Poses published.
    seq: u64,
}

impl Perception {
    /// The filter of `scenario` with `settings`, its cameras' `intrinsics`
    /// given in the scenario's order (from [`Intrinsics::of_camera`]; the
    /// caller reads calibration files).
    ///
    /// # Errors
    /// A bad setting, a count of intrinsics that is not the scenario's
    /// cameras', or a detector that cannot be made.
    pub fn new(
        scenario: Scenario,
        intrinsics: Vec<Intrinsics>,
        settings: Settings,
    ) -> Result<Self, SettingsError> {
        settings.validate()?;
        let specs = &scenario.perception.cameras;
        if intrinsics.len() != specs.len() {
            return Err(SettingsError::Cameras {
                given: intrinsics.len(),
                cameras: specs.len(),
            });
        }
        let cameras = specs
            .iter()
            .zip(intrinsics)
            .map(|(spec, intrinsics)| {
                intrinsics
                    .validate()
                    .map_err(|source| SettingsError::Camera {
                        camera: spec.name.clone(),
                        source,
                    })?;
                Ok((
                    spec.name.clone(),
                    Camera {
                        spec: spec.clone(),
                        intrinsics,
                    },
                ))
            })
            .collect::<Result<HashMap<_, _>, SettingsError>>()?;
        let n = scenario.components.len();
        let mut models: Vec<Vec<TagModel>> = vec![Vec::new(); n];
        for t in &scenario.perception.tags {
            if let Some(model) = models.get_mut(usize::from(t.component.0)) {
                model.push(TagModel {
                    id: t.id,
                    size: t.size,
                    offset: t.offset,
                });
            }
        }
        let tags = scenario
            .perception
            .tags
            .iter()
            .filter(|t| usize::from(t.component.0) < n)
            .map(|t| (t.id, (t.component, t.offset)))
            .collect();
        let detector = Detector::new(
            &[Family::Tag36h11],
            DetectorConfig {
                quad_decimate: settings.decimate,
                threads: settings.threads,
                ..DetectorConfig::default()
            },
        )?;
        Ok(Self {
            limits: Consistency {
                max_position_error: settings.max_position_error,
                max_angle_error: settings.max_angle_error_deg.to_radians(),
            },
            // Frame stamps are wall-clock: at `--speed K` frames come K
            // times as often, and the gains are meant for that period.
            gains: Gains {
                period_s: settings.frame_period_s,
                ..Gains::default()
            },
            fit: FitLimits {
                max_reprojection_px: settings.max_reprojection_px,
                max_ambiguity: settings.max_ambiguity,
                ..FitLimits::default()
            },
            rules: Rules {
                choice: Choice::default(),
                consensus: Consensus {
                    max_distance_error: settings.bundle_max_distance_error,
                    max_angle_error: settings.bundle_max_angle_error_deg.to_radians(),
                },
            },
            gate: (settings.gate_reinit_after > 0).then(|| Gate {
                max_position: settings.gate_position,
                max_yaw: settings.gate_yaw_deg.to_radians(),
                reinit_after: settings.gate_reinit_after,
            }),
            stale_us: scenario.runtime.perception_stale_ms.saturating_mul(1000),
            detector,
            holds: Holds::default(),
            schedule: Schedule::new(settings.full_frame_every),
            frame_interval_us: HashMap::new(),
            last_frame: HashMap::new(),
            seen_by: vec![None; n],
            filters: vec![None; n],
            seq: 0,
            settings,
            cameras,
            models,
            tags,
            scenario,
        })
    }

    /// The scenario's tags the filter knows.
    #[must_use]
    pub fn tag_count(&self) -> usize {
        self.tags.len()
    }

    /// The scenario's cameras.
    #[must_use]
    pub fn camera_count(&self) -> usize {
        self.cameras.len()
    }

    /// Take in what arrived and say what to publish. `now_us` (wall-clock,
    /// µs) is read once, after the frames are detected: the poses' stamp and
    /// their staleness are as of then, not of when the input arrived.
    pub fn step(&mut self, input: Input, now_us: impl FnOnce() -> u64) -> Output {
        let mut out = Output::default();
        // Estimates per frame: (stamp, its camera, whether the filter
        // detected the frame itself, per component its estimates).
        let mut frames: Vec<(u64, String, bool, Estimates)> = Vec::new();
        for (camera, detections) in &input.detections {
            if let Some(estimates) = self.estimates_of_detections(camera, detections, &mut out) {
                self.note_interval(camera, detections.stamp_us);
                frames.push((detections.stamp_us, camera.clone(), false, estimates));
            }
        }
        for snapshot in &input.snapshots {
            self.holds
                .on_snapshot(snapshot, self.scenario.components.len());
        }
        // The newest frame per camera, cameras in name order; the ones it
        // replaced are counted as dropped by their numbers.
        let mut latest: BTreeMap<String, Frame> = BTreeMap::new();
        for (camera, frame) in input.frames {
            latest.insert(camera, frame);
        }
        for (camera, frame) in latest {
            if let Some(estimates) = self.estimates_of_frame(&camera, &frame, &mut out) {
                frames.push((frame.stamp_us, camera, true, estimates));
            }
        }
        for (stamp_us, camera, detected, estimates) in frames {
            self.filter(stamp_us, &camera, detected, &estimates, &mut out);
        }
        out.poses = self.poses(now_us());
        out
    }

    /// Estimates of the components from one camera's raw detections.
    fn estimates_of_detections(
        &self,
        camera: &str,
        detections: &Detections,
        out: &mut Output,
    ) -> Option<Estimates> {
        let Some(camera) = self.cameras.get(camera) else {
            out.add("unknown_camera", 1);
            return None;
        };
        let mut estimates = Estimates::new();
        for tag in &detections.tags {
            let Some((component, offset)) = self.tags.get(&tag.tag_id) else {
                out.add("unknown_tag", 1);
                continue;
            };
            let Ok(in_camera) = tag.pose.to_isometry("tag") else {
                continue;
            };
            // A detector's tag pose is one of its two planar solutions: the
            // ambiguity counts.
            let fit = Fit {
                reprojection_px: tag.reprojection_px,
                ambiguity: tag.ambiguity,
                ambiguity_counts: true,
            };
            let Some(quality) = self.verdict(&fit, out) else {
                continue;
            };
            estimates.entry(*component).or_default().push(Measured {
                pose: component_from_tag(&camera.spec.pose, &in_camera, offset),
                weight: tag.quality.max(1e-3) * quality,
                quality,
            });
        }
        Some(estimates)
    }

    /// An estimate's quality weight, or `None` (counted) when it is
    /// refused.
    fn verdict(&self, fit: &Fit, out: &mut Output) -> Option<f64> {
        match judge(fit, &self.fit) {
            Verdict::Use(w) => Some(w),
            Verdict::PoorFit => {
                out.add("rejected_poor_fit", 1);
                None
            }
            Verdict::Ambiguous => {
                out.add("rejected_ambiguous", 1);
                None
            }
        }
    }

    /// A camera's smoothed interval between frames (or detections), from
    /// their stamps.
    fn note_interval(&mut self, name: &str, stamp_us: u64) {
        let interval = self
            .frame_interval_us
            .entry(name.to_owned())
            .or_insert((stamp_us, 0.0));
        if stamp_us > interval.0 {
            #[allow(clippy::cast_precision_loss)]
            let dt = (stamp_us - interval.0) as f64;
            interval.1 = if interval.1 > 0.0 {
                0.8 * interval.1 + 0.2 * dt
            } else {
                dt
            };
            interval.0 = stamp_us;
        }
    }

    /// The gains for a measurement of `camera`: for its measured frame
    /// interval once it has one (clamped to 1 ms – 10 s), else the nominal
    /// period.
    fn gains_of(&self, camera: &str) -> Gains {
        let measured = self
            .frame_interval_us
            .get(camera)
            .map(|(_, dt)| *dt / 1e6)
            .filter(|dt| *dt > 0.0);
        Gains {
            period_s: measured.map_or(self.gains.period_s, |dt| dt.clamp(1e-3, 10.0)),
            ..self.gains
        }
    }

    /// Estimates of the components from one camera frame: its tags
    /// detected, each component's bundle solved.
    fn estimates_of_frame(
        &mut self,
        name: &str,
        frame: &Frame,
        out: &mut Output,
    ) -> Option<Estimates> {
        // Frames skipped for this one: replaced in the ring or in the
        // batch, or lost on the way (the camera numbers its frames).
        let last = self.last_frame.entry(name.to_owned()).or_insert(frame.seq);
        out.add(
            "dropped_frames",
            usize::try_from(frame.seq.saturating_sub(last.saturating_add(1))).unwrap_or(usize::MAX),
        );
        *last = (*last).max(frame.seq);
        // The camera's frame interval (smoothed), from its stamps.
        self.note_interval(name, frame.stamp_us);
        let Some(Camera { spec, intrinsics }) = self.cameras.get(name) else {
            out.add("unknown_camera", 1);
            return None;
        };
        // Where it looked: a head's camera from the frame's own angles.
        let camera_in_table = match frame_camera_pose(spec, frame.pan_tilt) {
            Ok(pose) => pose,
            Err(e) => {
                out.add("no_head_angles", 1);
                out.error(e.to_string());
                return None;
            }
        };
        if (frame.width, frame.height) != (intrinsics.width, intrinsics.height) {
            out.add("bad_frames", 1);
            out.error(format!(
                "camera {name}: frame {}×{} but the scenario says {}×{}",
                frame.width, frame.height, intrinsics.width, intrinsics.height
            ));
            return None;
        }
        if u64::from(frame.width) * u64::from(frame.height) != frame.pixels.len() as u64 {
            out.add("bad_frames", 1);
            out.error(format!(
                "camera {name}: frame {}×{} with {} pixels",
                frame.width,
                frame.height,
                frame.pixels.len()
            ));
            return None;
        }
        let now_poses: Vec<Option<Isometry3<f64>>> = self
            .filters
            .iter()
            .map(|f| f.as_ref().map(|(f, _)| f.pose()))
            .collect();
        let view = GreyView {
            width: frame.width as usize,
            height: frame.height as usize,
            pixels: &frame.pixels,
        };
        let found = if self.settings.track {
            // Where each component's tags should be: a carried part's from
            // its hand, else its last estimate; `None` if it has no pose.
            let holds = &self.holds;
            let (track_margin, held_margin) =
                (self.settings.track_margin, self.settings.held_margin);
            let predicted = |c: usize| match (holds.carried(c), now_poses[c]) {
                (Some(p), _) => Some((p, held_margin)),
                (None, Some(p)) => Some((p, track_margin)),
                (None, None) => None,
            };
            let unknown = self
                .models
                .iter()
                .enumerate()
                .any(|(c, model)| !model.is_empty() && predicted(c).is_none());
            if self.schedule.whole(name, unknown) {
                out.add("whole_frames", 1);
                self.detector.detect(view)
            } else {
                out.add("tracked_frames", 1);
                let regions: Vec<_> = self
                    .models
                    .iter()
                    .enumerate()
                    .filter_map(|(c, model)| Some((model, predicted(c)?)))
                    .flat_map(|(model, (pose, margin))| {
                        tag_regions(intrinsics, &camera_in_table, &pose, model, margin)
                    })
                    .collect();
                detect_in(
                    &mut self.detector,
                    view,
                    &merge(&regions, view.width, view.height),
                )
            }
        } else {
            self.detector.detect(view)
        };
        let found = match found {
            Ok(f) => f,
            Err(e) => {
                out.error(format!("camera {name}: {e}"));
                return None;
            }
        };
        let (found, rejected) = reject_duplicates(found);
        out.add("duplicated_tag", rejected.len());
        out.add("frames_detected", 1);
        out.add("tags_detected", found.len());
        let floor = self.settings.min_decision_margin;
        let (found, doubtful): (Vec<_>, Vec<_>) = found
            .into_iter()
            .partition(|d| f64::from(d.decision_margin) >= floor);
        out.add("below_decision_margin", doubtful.len());
        let mut estimates = Estimates::new();
        for (c, model) in self.models.iter().enumerate() {
            if model.is_empty() {
                continue;
            }
            // At rest (no hand held it around the frame, by world-state): on
            // a support, where its height is known; else flat with z free (a
            // carried part is anywhere; the support prior snapped carried
            // parts passing a support's height onto it).
            let prior = if self.holds.rested(c, frame.stamp_us) {
                out.add("resting_estimates", 1);
                support_prior(
                    c,
                    &self.scenario.components,
                    &now_poses,
                    self.scenario.sim.table_height,
                    self.scenario.sim.gravity,
                )
            } else {
                TablePrior::Flat
            };
            let free = prior == TablePrior::Free;
            match estimate_with(
                model,
                &found,
                intrinsics,
                &camera_in_table,
                now_poses[c].as_ref(),
                prior,
                &self.rules,
            ) {
                Ok(e) => {
                    out.add("bundle_tags_dropped", e.dropped.len());
                    let fit = Fit {
                        reprojection_px: e.reprojection_px,
                        ambiguity: e.ambiguity,
                        ambiguity_counts: free && e.chosen == Chosen::FitAmbiguous,
                    };
                    let Some(quality) = self.verdict(&fit, out) else {
                        continue;
                    };
                    let id = ComponentId(u16::try_from(c).unwrap_or(u16::MAX));
                    // Weight among the frame's estimates: tags seen, times
                    // the fit's.
                    #[allow(clippy::cast_precision_loss)]
                    let weight = e.tags_seen as f64 * quality;
                    estimates.entry(id).or_default().push(Measured {
                        pose: e.pose,
                        weight,
                        quality,
                    });
                }
                Err(BundleError::NotSeen) => {}
                Err(_) => out.add("unsolved_component", 1),
            }
        }
        Some(estimates)
    }

    /// One frame's estimates into the components' filters: per component
    /// (in id order: the filters' state must not depend on hash order) the
    /// consistent estimates fused, the fused pose filtered.
    ///
    /// The filter's gains are for `camera`'s measured interval; its weight
    /// is the best quality among the estimates fused; a measurement outside
    /// the outlier gate is refused (not seen) unless world-state said a hand
    /// held the part since its last accepted one (a hand moves parts).
    fn filter(
        &mut self,
        stamp_us: u64,
        camera: &str,
        detected: bool,
        estimates: &Estimates,
        out: &mut Output,
    ) {
        let gains = self.gains_of(camera);
        for (id, estimates) in estimates {
            let weighted: Vec<(Isometry3<f64>, f64)> =
                estimates.iter().map(|m| (m.pose, m.weight)).collect();
            let Some((pose, used)) = fuse(&weighted, &self.limits) else {
                continue;
            };
            out.add("rejected_tag", estimates.len() - used);
            let quality = estimates
                .iter()
                .filter(|m| {
                    (m.pose.translation.vector - pose.translation.vector).norm()
                        <= self.limits.max_position_error
                        && m.pose.rotation.angle_to(&pose.rotation) <= self.limits.max_angle_error
                })
                .map(|m| m.quality)
                .fold(0.0, f64::max);
            let i = usize::from(id.0);
            let Some(slot) = self.filters.get_mut(i) else {
                continue;
            };
            #[allow(clippy::cast_precision_loss)]
            let t = stamp_us as f64 / 1e6;
            match slot {
                Some((f, seen)) => {
                    let gate = self.gate.filter(|_| !self.holds.held_since(i, *seen));
                    match f.update_gated(&pose, t, &gains, quality, gate.as_ref()) {
                        Update::Rejected => {
                            out.add("gate_rejections", 1);
                            continue;
                        }
                        Update::Reinitialised => {
                            out.add("gate_rejections", 1);
                            out.add("gate_reinitialised", 1);
                        }
                        Update::Accepted | Update::Ignored => {}
                    }
                    *seen = (*seen).max(stamp_us);
                }
                None => *slot = Some((AlphaBeta::new(&pose, t), stamp_us)),
            }
            if let Some(by) = self.seen_by.get_mut(i) {
                *by = detected.then(|| camera.to_owned());
            }
        }
    }

    /// Every component seen so far, at `now` (µs). A component is stale
    /// when not seen for the scenario's `perception_stale_ms`, or for three
    /// frame intervals of the camera that saw it last, whichever is longer:
    /// a camera at 2 frames a second (six synthetic cameras sharing two
    /// cores) looks at a part every half second, and one dropped frame must
    /// not stop the arms.
    fn poses(&mut self, now: u64) -> Option<ComponentPoses> {
        let components: Vec<ComponentPose> = self
            .filters
            .iter()
            .enumerate()
            .filter_map(|(i, f)| {
                let (filter, seen) = f.as_ref()?;
                let limit_us = self
                    .seen_by
                    .get(i)
                    .and_then(Option::as_ref)
                    .and_then(|c| self.frame_interval_us.get(c))
                    .map_or(self.stale_us, |(_, dt)| {
                        // Intervals are stamps' differences: finite, ≥ 0.
                        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                        let three = (3.0 * dt) as u64;
                        self.stale_us.max(three)
                    });
                Some(ComponentPose {
                    id: u16::try_from(i).ok()?,
                    pose: WirePose::from_isometry(&filter.pose()),
                    last_seen_us: *seen,
                    stale: now.saturating_sub(*seen) > limit_us,
                })
            })
            .collect();
        if components.is_empty() {
            return None;
        }
        self.seq += 1;
        Some(ComponentPoses {
            seq: self.seq,
            stamp_us: now,
            components,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::apriltag::{Detector, DetectorConfig};
    use crate::images::Grey;
    use crate::render::{RenderOptions, Renderer, TableScene};
    use bus::{SnapshotComponent, TagDetection};
    use world_state::{table_pose, yaw_of};

    /// A block (one 64 mm tag on its top face) and three 320×240 cameras
    /// 0.6 m above the table looking down: two fixed, `top` above the origin
    /// and `side` beside it, and `head` on a pan/tilt head above the origin.
    const SCENARIO: &str = r#"
[scenario]
name = "step"
steps = 1

[runtime]
perception_stale_ms = 1000

[[perception.camera]]
name = "top"
pose = [0.0, 0.0, 0.6, 180.0, 0.0, 0.0]
width = 320
height = 240
hfov_deg = 60.0

[[perception.camera]]
name = "side"
pose = [0.12, 0.05, 0.6, 180.0, 0.0, 0.0]
width = 320
height = 240
hfov_deg = 60.0

[[perception.camera]]
name = "head"
width = 320
height = 240
hfov_deg = 60.0
[perception.camera.head]
base = [0.0, 0.0, 0.6, 0.0, 0.0, 0.0]
camera_in_tilt = [0.0, 0.0, 0.0, 180.0, 0.0, 0.0]

[[component]]
name = "block"
kind = "pin"
size = [0.08, 0.08, 0.04]
goal = [0.0, 0.0, 0.02, 0.0]

[[arm]]
name = "left"
home = [-0.6, 0.0, 0.3, 0.0]
[arm.workspace]
min = [-1.6, -1.2, 0.0]
max = [1.6, 1.8, 0.6]
"#;

    /// A wall-clock stamp, µs.
    const T0: u64 = 1_700_000_000_000_000;
    const TOP: usize = 0;
    const SIDE: usize = 1;
    const HEAD: usize = 2;

    fn scenario() -> Scenario {
        Scenario::parse(SCENARIO, "step test").expect("scenario")
    }

    /// Full resolution: the tag is about 30 pixels wide.
    fn settings() -> Settings {
        Settings {
            decimate: 1.0,
            ..Settings::default()
        }
    }

    fn perception(s: &Scenario, settings: Settings) -> Perception {
        let lenses = s
            .perception
            .cameras
            .iter()
            .map(|c| Intrinsics::of_camera(c).expect("intrinsics"))
            .collect();
        Perception::new(s.clone(), lenses, settings).expect("perception")
    }

    /// Where the block is.
    fn truth() -> Isometry3<f64> {
        table_pose(0.02, -0.01, 0.02, 0.3)
    }

    /// The block at `at` seen by `camera`, its head (if any) at `pan_tilt`.
    fn render(s: &Scenario, camera: usize, at: &Isometry3<f64>, pan_tilt: [f64; 2]) -> Grey {
        let spec = &s.perception.cameras[camera];
        let pose = spec
            .head
            .map_or(spec.pose, |h| h.camera_in_table(pan_tilt[0], pan_tilt[1]));
        let scene = TableScene {
            parts: vec![(*at, s.components[0].size)],
            tags: s
                .perception
                .tags
                .iter()
                .map(|t| {
                    let bitmap = Family::Tag36h11.bitmap(t.id).expect("bitmap");
                    (bitmap, t.size, at * t.offset)
                })
                .collect(),
            hands: Vec::new(),
        };
        let lens = Intrinsics::of_camera(spec).expect("intrinsics");
        Renderer::new(&lens, 1).render(&scene.quads(&pose), &RenderOptions::default())
    }

    fn frame(image: &Grey, seq: u64, stamp_us: u64, pan_tilt: Option<[f64; 2]>) -> Frame {
        Frame {
            seq,
            stamp_us,
            width: u32::try_from(image.width).expect("width"),
            height: u32::try_from(image.height).expect("height"),
            pan_tilt,
            pixels: image.pixels.clone(),
        }
    }

    fn frames(frames: Vec<(&str, Frame)>) -> Input {
        Input {
            frames: frames.into_iter().map(|(c, f)| (c.to_owned(), f)).collect(),
            ..Input::default()
        }
    }

    /// The only component published, and its position (m) and yaw (°)
    /// errors from `truth`.
    fn only(out: &Output, truth: &Isometry3<f64>) -> (ComponentPose, f64, f64) {
        let poses = out.poses.as_ref().expect("poses published");
        assert_eq!(poses.components.len(), 1, "{poses:?}");
        let c = poses.components[0].clone();
        let pose = c.pose.to_isometry("pose").expect("pose");
        let dp = (pose.translation.vector - truth.translation.vector).norm();
        let dyaw = world_state::wrap_angle(yaw_of(&pose) - yaw_of(truth)).abs();
        (c, dp, dyaw.to_degrees())
    }

    #[test]
    fn a_rendered_frame_becomes_the_component_pose_near_the_truth() {
        let s = scenario();
        let mut p = perception(&s, settings());
        assert_eq!(
            p.step(Input::default(), || T0),
            Output::default(),
            "nothing seen: nothing to publish"
        );
        let image = render(&s, TOP, &truth(), [0.0, 0.0]);
        let out = p.step(frames(vec![("top", frame(&image, 1, T0, None))]), || {
            T0 + 20_000
        });
        assert!(out.errors.is_empty(), "{:?}", out.errors);
        assert_eq!(out.count("frames_detected"), 1);
        assert_eq!(out.count("tags_detected"), 1);
        let (c, dp, dyaw) = only(&out, &truth());
        assert_eq!((c.id, c.last_seen_us, c.stale), (0, T0, false));
        assert!(dp < 0.005, "{dp} m off");
        assert!(dyaw < 1.0, "{dyaw}° off");
        let poses = out.poses.as_ref().expect("poses");
        assert_eq!((poses.seq, poses.stamp_us), (1, T0 + 20_000));
        assert_eq!(
            out.fields(),
            vec![
                ("stale_components", serde_json::json!(0)),
                ("perceived_components", serde_json::json!(1)),
            ]
        );
        // Quiet: the same pose again, numbered on.
        let again = p.step(Input::default(), || T0 + 40_000);
        assert_eq!(again.poses.as_ref().expect("poses").seq, 2);
        assert_eq!(
            again.poses.expect("poses").components,
            out.poses.expect("poses").components
        );
    }

    /// A camera gone quiet: its component is published flagged stale (no
    /// fresh pose) once the limit has passed, and the status says how many
    /// are. The limit is the scenario's 1 s, or three of the camera's frame
    /// intervals when that is longer.
    #[test]
    fn a_camera_gone_quiet_makes_its_component_stale_after_the_limit_and_the_status_says_so() {
        let s = scenario();
        let image = render(&s, TOP, &truth(), [0.0, 0.0]);
        let stale_at = |p: &mut Perception, now: u64| {
            let out = p.step(Input::default(), || now);
            let (c, _, _) = only(&out, &truth());
            let field = out
                .fields()
                .into_iter()
                .find(|(k, _)| *k == "stale_components")
                .map(|(_, v)| v);
            assert_eq!(field, Some(serde_json::json!(usize::from(c.stale))));
            c
        };
        // One frame: no interval yet, the scenario's limit.
        let mut p = perception(&s, settings());
        p.step(frames(vec![("top", frame(&image, 1, T0, None))]), || T0);
        assert!(!stale_at(&mut p, T0 + 900_000).stale);
        let c = stale_at(&mut p, T0 + 1_100_000);
        assert!(c.stale);
        assert_eq!(c.last_seen_us, T0, "not seen since");
        // Two frames a second: three intervals, 1.5 s.
        let mut p = perception(&s, settings());
        for k in 0..3 {
            let stamp = T0 + k * 500_000;
            p.step(
                frames(vec![("top", frame(&image, k + 1, stamp, None))]),
                || stamp,
            );
        }
        let last = T0 + 1_000_000;
        assert!(!stale_at(&mut p, last + 1_400_000).stale);
        let c = stale_at(&mut p, last + 1_600_000);
        assert!(c.stale);
        assert_eq!(c.last_seen_us, last);
    }

    #[test]
    fn a_frame_of_the_wrong_size_or_pixel_count_is_counted_and_the_next_good_one_is_used() {
        let s = scenario();
        let mut p = perception(&s, settings());
        let small = Grey {
            width: 160,
            height: 120,
            pixels: vec![128; 160 * 120],
        };
        let out = p.step(frames(vec![("top", frame(&small, 1, T0, None))]), || T0);
        assert_eq!(out.count("bad_frames"), 1);
        assert!(out.errors[0].contains("160×120"), "{:?}", out.errors);
        assert_eq!(out.poses, None);
        let mut short = frame(&render(&s, TOP, &truth(), [0.0, 0.0]), 2, T0, None);
        short.pixels.truncate(1000);
        let out = p.step(frames(vec![("top", short)]), || T0);
        assert_eq!(out.count("bad_frames"), 1);
        assert!(out.errors[0].contains("1000 pixels"), "{:?}", out.errors);
        let elsewhere = frame(&small, 1, T0, None);
        let out = p.step(frames(vec![("nowhere", elsewhere)]), || T0);
        assert_eq!(out.count("unknown_camera"), 1);
        assert_eq!(out.poses, None);
        // Frames 3 and 4 never came.
        let image = render(&s, TOP, &truth(), [0.0, 0.0]);
        let out = p.step(
            frames(vec![("top", frame(&image, 5, T0 + 1, None))]),
            || T0 + 1,
        );
        assert_eq!(out.count("dropped_frames"), 2);
        assert_eq!(out.count("bad_frames"), 0);
        let (_, dp, _) = only(&out, &truth());
        assert!(dp < 0.005, "{dp} m off");
    }

    #[test]
    fn two_cameras_frames_are_both_detected_and_filtered_into_one_pose() {
        let s = scenario();
        let mut p = perception(&s, settings());
        let top = render(&s, TOP, &truth(), [0.0, 0.0]);
        let side = render(&s, SIDE, &truth(), [0.0, 0.0]);
        assert_ne!(top.pixels, side.pixels, "two views");
        let out = p.step(
            frames(vec![
                ("side", frame(&side, 1, T0 + 10_000, None)),
                ("top", frame(&top, 1, T0, None)),
            ]),
            || T0 + 20_000,
        );
        assert!(out.errors.is_empty(), "{:?}", out.errors);
        assert_eq!(out.count("frames_detected"), 2);
        assert_eq!(out.count("tags_detected"), 2);
        let (c, dp, dyaw) = only(&out, &truth());
        assert_eq!(c.last_seen_us, T0 + 10_000, "the newer of the two");
        assert!(dp < 0.005, "{dp} m off");
        assert!(dyaw < 1.0, "{dyaw}° off");
        // Of a camera's frames in one step only the newest is read, the
        // one it replaced counted as dropped.
        let out = p.step(
            frames(vec![
                ("top", frame(&top, 2, T0 + 30_000, None)),
                ("top", frame(&top, 3, T0 + 60_000, None)),
            ]),
            || T0 + 70_000,
        );
        assert_eq!(out.count("frames_detected"), 1);
        assert_eq!(out.count("dropped_frames"), 1);
        assert_eq!(only(&out, &truth()).0.last_seen_us, T0 + 60_000);
    }

    #[test]
    fn raw_detections_of_two_cameras_are_fused_per_frame_and_filtered_in_turn() {
        let s = scenario();
        let settings = Settings {
            frame_period_s: 0.04,
            ..settings()
        };
        let mut p = perception(&s, settings);
        let tag = &s.perception.tags[0];
        // What a camera at `camera` reports of the block at `at`.
        let seen = |camera: usize, at: &Isometry3<f64>| TagDetection {
            tag_id: tag.id,
            pose: WirePose::from_isometry(
                &(s.perception.cameras[camera].pose.inverse() * at * tag.offset),
            ),
            quality: 40.0,
            reprojection_px: 0.0,
            ambiguity: 0.0,
        };
        let off = table_pose(0.12, -0.01, 0.02, 0.3);
        let detections = |camera: &str, stamp_us, tags| {
            (
                camera.to_owned(),
                Detections {
                    seq: 1,
                    stamp_us,
                    tags,
                },
            )
        };
        // `top`: twice where the block is, once 10 cm off (rejected), and a
        // tag of no component.
        let mut stranger = seen(TOP, &truth());
        stranger.tag_id = 99;
        let input = Input {
            detections: vec![
                detections(
                    "top",
                    T0,
                    vec![
                        seen(TOP, &truth()),
                        seen(TOP, &off),
                        seen(TOP, &truth()),
                        stranger,
                    ],
                ),
                detections("nowhere", T0, vec![seen(TOP, &truth())]),
            ],
            ..Input::default()
        };
        let out = p.step(input, || T0);
        assert_eq!(out.count("rejected_tag"), 1);
        assert_eq!(out.count("unknown_tag"), 1);
        assert_eq!(out.count("unknown_camera"), 1);
        let (_, dp, dyaw) = only(&out, &truth());
        assert!(dp < 1e-9 && dyaw < 1e-6, "{dp} m, {dyaw}°");
        // `side`, one frame period later, 10 mm along x: the α-β filter
        // moves half way (α = 0.5 for one nominal period).
        let moved = table_pose(0.03, -0.01, 0.02, 0.3);
        let input = Input {
            detections: vec![detections("side", T0 + 40_000, vec![seen(SIDE, &moved)])],
            ..Input::default()
        };
        let out = p.step(input, || T0 + 40_000);
        let (c, _, _) = only(&out, &truth());
        let pose = c.pose.to_isometry("pose").expect("pose");
        let expected = truth().translation.vector.x + 0.005;
        assert!(
            (pose.translation.vector.x - expected).abs() < 1e-6,
            "x {} (expected {expected})",
            pose.translation.vector.x
        );
        assert_eq!(c.last_seen_us, T0 + 40_000);
    }

    /// What camera `camera` of `s` reports of the block at `at`, with its
    /// fit.
    fn seen_with(
        s: &Scenario,
        camera: usize,
        at: &Isometry3<f64>,
        reprojection_px: f64,
        ambiguity: f64,
    ) -> TagDetection {
        let tag = &s.perception.tags[0];
        TagDetection {
            tag_id: tag.id,
            pose: WirePose::from_isometry(
                &(s.perception.cameras[camera].pose.inverse() * at * tag.offset),
            ),
            quality: 40.0,
            reprojection_px,
            ambiguity,
        }
    }

    fn detected(camera: &str, stamp_us: u64, tags: Vec<TagDetection>) -> Input {
        Input {
            detections: vec![(
                camera.to_owned(),
                Detections {
                    seq: 1,
                    stamp_us,
                    tags,
                },
            )],
            ..Input::default()
        }
    }

    fn x_of(out: &Output) -> f64 {
        let (c, _, _) = only(out, &truth());
        c.pose
            .to_isometry("pose")
            .expect("pose")
            .translation
            .vector
            .x
    }

    #[test]
    fn poorly_fitting_and_ambiguous_tag_poses_are_refused_and_counted() {
        let s = scenario();
        let mut p = perception(&s, settings());
        let out = p.step(
            detected(
                "top",
                T0,
                vec![
                    seen_with(&s, TOP, &truth(), 4.0, 0.0),
                    seen_with(&s, TOP, &truth(), 0.2, 0.95),
                ],
            ),
            || T0,
        );
        assert_eq!(out.count("rejected_poor_fit"), 1);
        assert_eq!(out.count("rejected_ambiguous"), 1);
        assert_eq!(out.poses, None, "nothing usable");
        let out = p.step(
            detected("top", T0 + 1, vec![seen_with(&s, TOP, &truth(), 0.2, 0.1)]),
            || T0 + 1,
        );
        assert_eq!(
            out.count("rejected_poor_fit") + out.count("rejected_ambiguous"),
            0
        );
        assert!(out.poses.is_some());
    }

    #[test]
    fn a_down_weighted_pose_moves_the_filter_less() {
        let s = scenario();
        let step_to = |px: f64| {
            let mut p = perception(
                &s,
                Settings {
                    frame_period_s: 0.04,
                    ..settings()
                },
            );
            p.step(
                detected("top", T0, vec![seen_with(&s, TOP, &truth(), 0.0, 0.0)]),
                || T0,
            );
            let moved = table_pose(0.03, -0.01, 0.02, 0.3);
            x_of(&p.step(
                detected(
                    "side",
                    T0 + 40_000,
                    vec![seen_with(&s, SIDE, &moved, px, 0.0)],
                ),
                || T0 + 40_000,
            ))
        };
        let x0 = truth().translation.vector.x;
        assert!((step_to(0.0) - (x0 + 0.005)).abs() < 1e-6, "α = 0.5");
        // 2 px: weight 1/5, 1 − 0.5^0.2 of the way.
        let expected = x0 + 0.01 * (1.0 - 0.5f64.powf(0.2));
        assert!((step_to(2.0) - expected).abs() < 1e-6, "{}", step_to(2.0));
    }

    #[test]
    fn the_filter_smooths_at_the_cameras_measured_rate() {
        // Detections twice a second while the nominal period is 1/30 s: the
        // gains are for the camera's half second, so a 10 mm step moves the
        // filter half way (with the nominal period, α(0.5 s) ≈ 1).
        let s = scenario();
        let mut p = perception(&s, settings());
        for k in 0..3 {
            let stamp = T0 + k * 500_000;
            p.step(
                detected("top", stamp, vec![seen_with(&s, TOP, &truth(), 0.0, 0.0)]),
                || stamp,
            );
        }
        let moved = table_pose(0.03, -0.01, 0.02, 0.3);
        let stamp = T0 + 1_500_000;
        let x = x_of(&p.step(
            detected("top", stamp, vec![seen_with(&s, TOP, &moved, 0.0, 0.0)]),
            || stamp,
        ));
        let expected = truth().translation.vector.x + 0.005;
        assert!((x - expected).abs() < 1e-6, "x {x}, expected {expected}");
    }

    #[test]
    fn the_gate_refuses_a_jump_re_initialises_after_three_and_lets_a_held_part_move() {
        let s = scenario();
        let settings = Settings {
            frame_period_s: 0.04,
            gate_reinit_after: 3,
            ..settings()
        };
        let mut p = perception(&s, settings);
        let jumped = table_pose(0.12, -0.01, 0.02, 0.3);
        let at = |k: u64| T0 + k * 40_000;
        for k in 0..5 {
            p.step(
                detected("top", at(k), vec![seen_with(&s, TOP, &truth(), 0.0, 0.0)]),
                || at(k),
            );
        }
        let x0 = truth().translation.vector.x;
        for k in 5..7 {
            let out = p.step(
                detected("top", at(k), vec![seen_with(&s, TOP, &jumped, 0.0, 0.0)]),
                || at(k),
            );
            assert_eq!(out.count("gate_rejections"), 1);
            assert!((x_of(&out) - x0).abs() < 1e-9, "unmoved");
            let (c, _, _) = only(&out, &truth());
            assert_eq!(c.last_seen_us, at(4), "a refused pose is not a sighting");
        }
        let out = p.step(
            detected("top", at(7), vec![seen_with(&s, TOP, &jumped, 0.0, 0.0)]),
            || at(7),
        );
        assert_eq!(out.count("gate_reinitialised"), 1);
        assert!((x_of(&out) - 0.12).abs() < 1e-9, "started again there");
        // A part a hand held since its last estimate is not gated.
        let snapshot = WorldSnapshot {
            seq: 1,
            stamp_us: at(8),
            components: vec![SnapshotComponent {
                id: 0,
                pose: WirePose::from_isometry(&jumped),
                goal: WirePose::from_isometry(&s.components[0].goal),
                goal_loss: 0.0,
                placed: false,
                held_by: Some(0),
                stale: false,
            }],
        };
        let mut input = detected("top", at(9), vec![seen_with(&s, TOP, &truth(), 0.0, 0.0)]);
        input.snapshots.push(snapshot);
        let out = p.step(input, || at(9));
        assert_eq!(out.count("gate_rejections"), 0);
        assert!(x_of(&out) < 0.12 - 0.01, "moved toward it: {}", x_of(&out));
        // No gate at all with --gate-reinit-after 0.
        let mut p = perception(
            &s,
            Settings {
                gate_reinit_after: 0,
                ..settings
            },
        );
        p.step(
            detected("top", at(0), vec![seen_with(&s, TOP, &truth(), 0.0, 0.0)]),
            || at(0),
        );
        let out = p.step(
            detected("top", at(1), vec![seen_with(&s, TOP, &jumped, 0.0, 0.0)]),
            || at(1),
        );
        assert_eq!(out.count("gate_rejections"), 0);
    }

    #[test]
    fn tags_below_the_decision_margin_floor_are_left_out_of_a_frame() {
        let s = scenario();
        let image = render(&s, TOP, &truth(), [0.0, 0.0]);
        let solve = |floor| {
            let mut p = perception(
                &s,
                Settings {
                    min_decision_margin: floor,
                    ..settings()
                },
            );
            p.step(frames(vec![("top", frame(&image, 1, T0, None))]), || T0)
        };
        let out = solve(MIN_DECISION_MARGIN);
        assert_eq!(out.count("below_decision_margin"), 0);
        assert!(out.poses.is_some());
        // A floor above any grey level's difference from the threshold.
        let out = solve(256.0);
        assert_eq!(out.count("tags_detected"), 1);
        assert_eq!(out.count("below_decision_margin"), 1);
        assert_eq!(out.poses, None);
    }

    /// A beam with three tags on its top face, seen by `top`; `render`ed
    /// with its middle tag 4 cm off its place.
    const BEAM: &str = r#"
[scenario]
name = "beam"
steps = 1

[[perception.camera]]
name = "top"
pose = [0.0, 0.0, 0.6, 180.0, 0.0, 0.0]
width = 640
height = 480
hfov_deg = 60.0

[[perception.tag]]
id = 1
component = "beam"
offset = [-0.12, 0.0, 0.02, 0.0]
size = 0.032

[[perception.tag]]
id = 2
component = "beam"
offset = [0.0, 0.0, 0.02, 0.0]
size = 0.032

[[perception.tag]]
id = 3
component = "beam"
offset = [0.12, 0.0, 0.02, 0.0]
size = 0.032

[[component]]
name = "beam"
kind = "beam"
size = [0.3, 0.04, 0.04]
goal = [0.0, 0.0, 0.02, 0.0]

[[arm]]
name = "left"
home = [-0.6, 0.0, 0.3, 0.0]
[arm.workspace]
min = [-1.6, -1.2, 0.0]
max = [1.6, 1.8, 0.6]
"#;

    #[test]
    fn a_tag_stuck_off_its_place_is_dropped_from_the_bundle_and_counted() {
        let s = Scenario::parse(BEAM, "beam test").expect("scenario");
        let at = table_pose(0.01, 0.02, 0.02, 0.2);
        let render_with = |shift: f64| {
            let spec = &s.perception.cameras[0];
            let scene = TableScene {
                parts: vec![(at, s.components[0].size)],
                tags: s
                    .perception
                    .tags
                    .iter()
                    .map(|t| {
                        let bitmap = Family::Tag36h11.bitmap(t.id).expect("bitmap");
                        let off = if t.id == 2 { shift } else { 0.0 };
                        (
                            bitmap,
                            t.size,
                            at * Isometry3::translation(off, 0.0, 0.0) * t.offset,
                        )
                    })
                    .collect(),
                hands: Vec::new(),
            };
            let lens = Intrinsics::of_camera(spec).expect("intrinsics");
            Renderer::new(&lens, 1).render(&scene.quads(&spec.pose), &RenderOptions::default())
        };
        let solve = |image: &Grey| {
            let mut p = perception(&s, settings());
            p.step(frames(vec![("top", frame(image, 1, T0, None))]), || T0)
        };
        let out = solve(&render_with(0.0));
        assert_eq!(out.count("tags_detected"), 3);
        assert_eq!(out.count("bundle_tags_dropped"), 0);
        let out = solve(&render_with(0.04));
        assert_eq!(out.count("tags_detected"), 3);
        assert_eq!(out.count("bundle_tags_dropped"), 1);
        let (_, dp, dyaw) = only(&out, &at);
        assert!(dp < 0.003, "{dp} m off");
        assert!(dyaw < 0.5, "{dyaw}° off");
    }

    /// The measurement docs/perception.md quotes ("Estimates that know when
    /// they are wrong"): 24 renders of the three-tag beam at poses across
    /// the view, the middle tag stuck 4 cm off its place in every other
    /// one, each frame solved by a fresh filter with the default settings.
    /// Run with `--nocapture` for the counts.
    #[test]
    fn over_24_renders_a_displaced_tag_is_dropped_every_time_and_no_good_one_is() {
        let s = Scenario::parse(BEAM, "beam test").expect("scenario");
        let spec = &s.perception.cameras[0];
        let lens = Intrinsics::of_camera(spec).expect("intrinsics");
        let mut detector = Detector::new(
            &[Family::Tag36h11],
            DetectorConfig {
                quad_decimate: 1.0,
                ..DetectorConfig::default()
            },
        )
        .expect("detector");
        let (mut dropped, mut kept_wrongly, mut refused) = (0, 0, 0);
        let (mut loose_refused, mut loose_worst_mm) = (0, 0.0f64);
        let (mut worst_mm, mut worst_deg, mut min_margin) = (0.0f64, 0.0f64, f32::INFINITY);
        for k in 0..24u32 {
            let t = f64::from(k);
            let at = table_pose(
                0.07 * (0.9 * t).sin(),
                0.05 * (1.3 * t).cos(),
                0.02,
                0.45 * t,
            );
            let shift = if k % 2 == 1 { 0.04 } else { 0.0 };
            let scene = TableScene {
                parts: vec![(at, s.components[0].size)],
                tags: s
                    .perception
                    .tags
                    .iter()
                    .map(|tag| {
                        let bitmap = Family::Tag36h11.bitmap(tag.id).expect("bitmap");
                        let off = if tag.id == 2 { shift } else { 0.0 };
                        (
                            bitmap,
                            tag.size,
                            at * Isometry3::translation(off, 0.0, 0.0) * tag.offset,
                        )
                    })
                    .collect(),
                hands: Vec::new(),
            };
            let image = Renderer::new(&lens, 2).render(
                &scene.quads(&spec.pose),
                &RenderOptions {
                    seed: u64::from(k),
                    ..RenderOptions::default()
                },
            );
            let found = detector.detect(image.view()).expect("detect");
            assert_eq!(found.len(), 3, "scene {k}");
            for d in &found {
                min_margin = min_margin.min(d.decision_margin);
            }
            let mut p = perception(&s, settings());
            let out = p.step(frames(vec![("top", frame(&image, 1, T0, None))]), || T0);
            let n = out.count("bundle_tags_dropped");
            refused += out.count("rejected_poor_fit")
                + out.count("rejected_ambiguous")
                + out.count("below_decision_margin");
            if shift > 0.0 {
                dropped += n;
                kept_wrongly += u64::from(n == 0);
                // Without the consensus: the joint fit shows the tag.
                let mut loose = perception(
                    &s,
                    Settings {
                        bundle_max_distance_error: 1.0,
                        bundle_max_angle_error_deg: 180.0,
                        ..settings()
                    },
                );
                let out = loose.step(frames(vec![("top", frame(&image, 1, T0, None))]), || T0);
                loose_refused += out.count("rejected_poor_fit");
                if let Some(poses) = &out.poses {
                    let (_, dp, _) = only(&out, &at);
                    assert_eq!(poses.components.len(), 1);
                    loose_worst_mm = loose_worst_mm.max(dp * 1000.0);
                }
            } else {
                assert_eq!(n, 0, "scene {k}: a good tag dropped");
            }
            let (_, dp, dyaw) = only(&out, &at);
            worst_mm = worst_mm.max(dp * 1000.0);
            worst_deg = worst_deg.max(dyaw);
        }
        println!(
            "24 scenes, 12 with a tag 4 cm off: {dropped} tags dropped, {kept_wrongly} displaced \
             tags kept, {refused} estimates refused; worst pose error {worst_mm:.2} mm, \
             {worst_deg:.3}° yaw; smallest decision margin {min_margin:.1}; without the \
             consensus {loose_refused} of the 12 refused as poor fits, the others off by up to \
             {loose_worst_mm:.1} mm"
        );
        assert!(loose_refused > 0);
        assert_eq!((dropped, kept_wrongly, refused), (12, 0, 0));
        assert!(
            worst_mm < 3.0 && worst_deg < 0.5,
            "{worst_mm} mm {worst_deg}°"
        );
        assert!(f64::from(min_margin) > MIN_DECISION_MARGIN);
    }

    #[test]
    fn a_head_cameras_frame_is_solved_where_its_own_angles_say_it_looked() {
        let s = scenario();
        let turned = [0.4, 0.1];
        let image = render(&s, HEAD, &truth(), turned);
        let solve = |pan_tilt| {
            let mut p = perception(&s, settings());
            p.step(
                frames(vec![("head", frame(&image, 1, T0, pan_tilt))]),
                || T0,
            )
        };
        let (_, dp, dyaw) = only(&solve(Some(turned)), &truth());
        assert!(dp < 0.005, "{dp} m off");
        assert!(dyaw < 1.0, "{dyaw}° off");
        // The same image taken at the configured angles: turned by the pan.
        let (_, _, dyaw) = only(&solve(Some([0.0, 0.0])), &truth());
        assert!((dyaw - 0.4f64.to_degrees()).abs() < 2.0, "{dyaw}°");
        let out = solve(None);
        assert_eq!(out.count("no_head_angles"), 1);
        assert!(out.errors[0].contains("head angles"), "{:?}", out.errors);
        assert_eq!(out.poses, None);
    }

    #[test]
    fn tracking_reads_the_whole_frame_until_the_component_is_known_then_its_region() {
        let s = scenario();
        let mut p = perception(
            &s,
            Settings {
                track: true,
                ..settings()
            },
        );
        let image = render(&s, TOP, &truth(), [0.0, 0.0]);
        let out = p.step(frames(vec![("top", frame(&image, 1, T0, None))]), || T0);
        assert_eq!(
            (out.count("whole_frames"), out.count("tracked_frames")),
            (1, 0)
        );
        // Moved 1 cm (within the 3 cm margin): found in its region.
        let moved = table_pose(0.03, -0.01, 0.02, 0.3);
        let image = render(&s, TOP, &moved, [0.0, 0.0]);
        let out = p.step(
            frames(vec![("top", frame(&image, 2, T0 + 33_333, None))]),
            || T0 + 33_333,
        );
        assert_eq!(
            (out.count("whole_frames"), out.count("tracked_frames")),
            (0, 1)
        );
        assert_eq!(out.count("tags_detected"), 1);
        assert_eq!(only(&out, &moved).0.last_seen_us, T0 + 33_333);
    }

    #[test]
    fn a_part_no_hand_holds_is_solved_on_its_support_and_a_held_one_is_not() {
        let s = scenario();
        let image = render(&s, TOP, &truth(), [0.0, 0.0]);
        let snapshot = |held_by| WorldSnapshot {
            seq: 1,
            stamp_us: T0 + 5_000,
            components: vec![SnapshotComponent {
                id: 0,
                pose: WirePose::from_isometry(&truth()),
                goal: WirePose::from_isometry(&s.components[0].goal),
                goal_loss: 0.0,
                placed: false,
                held_by,
                stale: false,
            }],
        };
        let solve = |held_by| {
            let mut p = perception(&s, settings());
            let input = Input {
                snapshots: vec![snapshot(held_by)],
                frames: vec![("top".to_owned(), frame(&image, 1, T0, None))],
                ..Input::default()
            };
            p.step(input, || T0 + 5_000)
        };
        let out = solve(None);
        assert_eq!(out.count("resting_estimates"), 1);
        let (c, _, _) = only(&out, &truth());
        let z = c
            .pose
            .to_isometry("pose")
            .expect("pose")
            .translation
            .vector
            .z;
        assert!((z - 0.02).abs() < 1e-9, "on the table: z {z}");
        assert_eq!(solve(Some(0)).count("resting_estimates"), 0);
    }

    #[test]
    fn bad_settings_name_their_flag_and_intrinsics_must_match_the_cameras() {
        let bad = |s: Settings| s.validate().expect_err("refused").to_string();
        let e = bad(Settings {
            track_margin: -0.1,
            ..Settings::default()
        });
        assert_eq!(e, "--track-margin: -0.1 is not a distance in metres");
        let e = bad(Settings {
            max_angle_error_deg: f64::NAN,
            ..Settings::default()
        });
        assert!(e.starts_with("--max-angle-error-deg: NaN"), "{e}");
        let e = bad(Settings {
            decimate: 0.5,
            ..Settings::default()
        });
        assert!(e.starts_with("--decimate: 0.5"), "{e}");
        let e = bad(Settings {
            frame_period_s: 0.0,
            ..Settings::default()
        });
        assert!(e.contains("frame period"), "{e}");
        assert!(Settings::default().validate().is_ok());
        let s = scenario();
        let e =
            Perception::new(s.clone(), Vec::new(), Settings::default()).expect_err("no intrinsics");
        assert_eq!(
            e.to_string(),
            "intrinsics for 0 cameras, but the scenario has 3"
        );
    }
}
