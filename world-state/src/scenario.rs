//! Scenario files (TOML): components with goals, arms with workspaces,
//! randomisation of initial poses, thresholds, step size and step count.
//! The format is documented in `docs/scenarios.md`.
//!
//! Parsing is two-stage: serde reads the raw file (unknown keys are errors),
//! then [`Scenario::from_raw`] checks every value and reports the first bad
//! one by its field path, e.g. `component[2].size`.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use crate::feature::table_pose;
use crate::model::{ArmId, ArmMount, ArmSpec, ComponentId, ComponentKind, ComponentSpec};
use crate::workspace::{Reach, Workspace};

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error (in the message, not a source: printed once).
        error: std::io::Error,
    },
    /// The file is not valid TOML or does not match the format.
    #[error("scenario {origin} is not a valid scenario file: {message}")]
    Parse {
        /// File path or `<string>`.
        origin: String,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// A process was asked to run an arm the scenario does not have.
    #[error("scenario {origin} has no arm `{arm}` (its arms: {known})")]
    UnknownArm {
        /// File path.
        origin: String,
        /// The name asked for.
        arm: String,
        /// The scenario's arm names, comma-separated.
        known: String,
    },
    /// A value is out of range or inconsistent.
    #[error("scenario {origin}: field `{field}` {reason}")]
    Invalid {
        /// File path or `<string>`.
        origin: String,
        /// Path of the offending field, e.g. `component[2].size`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl ScenarioError {
    /// The field path of an [`ScenarioError::Invalid`] error.
    #[must_use]
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// Planner parameters (the paper's `t_s`, `ε`, `ε_g` and the decisions of
/// `docs/method.md`). Plain data; the planner in `agent-arm` reads it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerParams {
    /// Step size `t_s` of equation `eq:gradient_update`.
    pub step_size: f64,
    /// `ε` of equation `eq:contact_dynamics`: contact when the squared
    /// hand–component feature distance is below it.
    pub contact_threshold: f64,
    /// `ε_g`: a component with goal loss at or below it counts as placed.
    pub goal_threshold: f64,
    /// A carried component whose goal lies inside the hand's set is
    /// released once its goal loss is at or below this (≤ `ε_g`): placed
    /// more precisely than the placed test asks, so perception noise does
    /// not flip a just-placed part back above `ε_g` and draw the arm into
    /// re-placing it forever.
    pub release_threshold: f64,
    /// While a hand still works on its own part, another part becomes
    /// eligible only above this goal loss (≥ `ε_g`), not above `ε_g`: a
    /// placed part that perception noise or a neighbour's nudge lifts just
    /// over `ε_g` waits until the hand is free, instead of drawing it away
    /// from the part in progress and back.
    pub reopen_threshold: f64,
    /// Height of the pre-grasp above the component, m.
    pub pregrasp_height: f64,
    /// Squared horizontal feature distance below which the hand descends
    /// from the pre-grasp to the grasp (and a carried component from the
    /// pre-place to its goal).
    pub pregrasp_switch: f64,
    /// Height above the goal a carried component travels at until it is
    /// aligned over the goal (the pre-place), m.
    pub preplace_height: f64,
    /// Squared distance in the table plane (m²) below which a carried
    /// component descends from its pre-place to its goal, its yaw within
    /// `pregrasp_switch` (a part lowered from farther sweeps its neighbours
    /// along the table).
    pub preplace_switch: f64,
    /// `σ²` of the smooth contact surrogate `P̃ = exp(−d²/σ²)`, m².
    pub contact_scale: f64,
    /// Weight `μ` of the log barrier for the workspace constraints.
    pub barrier_weight: f64,
    /// Largest hand translation per tick (trust region), m.
    pub max_translation: f64,
    /// Largest hand yaw change per tick, rad.
    pub max_rotation: f64,
    /// Margin inside the workspace used when judging how far a component
    /// can still be improved by this hand, m.
    pub workspace_margin: f64,
    /// A free component whose goal lies outside this hand's set is picked up
    /// again only when it is this much farther from its goal than the hand
    /// can bring it, m (hysteresis at handovers).
    pub handover_tolerance: f64,
    /// A part this hand has already let go of `k` times ranks in the
    /// selection at `repeat_cost^k` times its energy (≥ 1; 1 turns it off):
    /// a part that keeps being knocked out of place by the hand's own work
    /// elsewhere (two placed parts with a loose one wedged between them)
    /// gives way to the other parts instead of being re-placed forever.
    pub repeat_cost: f64,
    /// A hand carrying a part lets it go where it is once it has not moved
    /// (within 0.5 mm) for this many ticks in a row: blocked.
    pub stall_ticks: u32,
}

impl Default for PlannerParams {
    fn default() -> Self {
        Self {
            step_size: 0.2,
            contact_threshold: 1e-4,
            goal_threshold: 1e-4,
            release_threshold: 2.5e-5,
            reopen_threshold: 2e-4,
            pregrasp_height: 0.16,
            pregrasp_switch: 0.01,
            preplace_height: 0.1,
            preplace_switch: 1e-3,
            contact_scale: 1.0,
            barrier_weight: 1e-5,
            max_translation: 0.1,
            max_rotation: 0.5,
            workspace_margin: 0.02,
            handover_tolerance: 0.05,
            repeat_cost: 4.0,
            stall_ticks: 5,
        }
    }
}

/// Simulation parameters of the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimParams {
    /// Height of the table plane, m.
    pub table_height: f64,
    /// Penetration depth tolerated between touching components (mating
    /// clearance), m. Deeper overlaps are resolved by pushing.
    pub contact_slop: f64,
    /// Longest hand translation between two contact resolutions, m.
    pub substep_length: f64,
    /// A closing gripper grasps the nearest free component whose squared
    /// feature distance to the hand is below this.
    pub grasp_threshold: f64,
    /// With a positive value, a closing gripper grasps a part whose grasp
    /// position lies within `√grasp_threshold` of the hand and whose yaw is
    /// within this many degrees of the hand's: a parallel gripper squeezing
    /// a beam turns it into line with its fingers. 0 (the default, the
    /// paper's contact test): position and yaw together in the feature
    /// distance, where `grasp_threshold` = 1e-4 allows 0.57° of yaw — less
    /// than a 20-pixel AprilTag's yaw error (`docs/perception.md`).
    pub grasp_yaw_tolerance_deg: f64,
    /// A carried part that is held back this far from where the arm moved
    /// the hand (blocked against something that cannot be pushed) slips out
    /// of the gripper, m.
    pub slip_distance: f64,
    /// Quasi-static gravity: a part no hand holds settles straight down
    /// onto what lies under it (the table, or the top of a part its
    /// footprint overlaps), without tipping. Off by default: the paper's
    /// simulation has none, and the square's goals float 2 cm above the
    /// table. With it on, every goal must rest on the table or on other
    /// goals.
    pub gravity: bool,
    /// The hand is a collider: the gripper's body, a box of `hand_size`
    /// whose bottom face lies `hand_clearance` above the grasp point,
    /// pushes the parts it moves through (the fingers are taken as thin
    /// and in line with the part they close on). Off by default (the
    /// paper's hands are points).
    pub hand_collider: bool,
    /// Extents of the gripper body in the hand frame (x along the part's
    /// long axis, y across the fingers, z up), m.
    pub hand_size: [f64; 3],
    /// Height of the gripper body's bottom face above the grasp point, m.
    pub hand_clearance: f64,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            table_height: 0.0,
            contact_slop: 0.003,
            substep_length: 0.01,
            grasp_threshold: 1e-4,
            grasp_yaw_tolerance_deg: 0.0,
            slip_distance: 0.05,
            gravity: false,
            hand_collider: false,
            hand_size: [0.06, 0.14, 0.075],
            hand_clearance: 0.045,
        }
    }
}

/// Rates, limits and timeouts of a running cell (multi-process runtime).
/// Rates and speeds are in simulated time and scale with `--speed`;
/// timeouts are wall-clock, since they protect real hardware.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeParams {
    /// Planner ticks per second of each agent-arm.
    pub tick_hz: f64,
    /// World snapshots per second.
    pub snapshot_hz: f64,
    /// Bridge control cycles per second.
    pub control_hz: f64,
    /// Camera frames per second (simulated camera).
    pub camera_hz: f64,
    /// A peer's sub-goal older than this counts as gone, ms.
    pub peer_stale_ms: u64,
    /// An agent holds still when its inputs are older than this, ms.
    pub input_stale_ms: u64,
    /// A component not seen for this long is marked stale, ms.
    pub perception_stale_ms: u64,
    /// The bridge stops the hand when no target arrived for this long, ms.
    pub watchdog_ms: u64,
    /// When the arm's agent process is gone (its liveliness token vanished)
    /// for this long, its bridge opens the gripper, leaving the part on the
    /// table for the other arms to take over, ms. 0: never (the gripper
    /// keeps holding until an agent commands it).
    pub agent_lost_release_ms: u64,
    /// Largest hand speed, m/s.
    pub max_speed: f64,
    /// Largest hand acceleration, m/s².
    pub max_accel: f64,
    /// Largest hand yaw rate, rad/s.
    pub max_yaw_rate: f64,
}

impl Default for RuntimeParams {
    fn default() -> Self {
        Self {
            tick_hz: 10.0,
            snapshot_hz: 30.0,
            control_hz: 100.0,
            camera_hz: 30.0,
            peer_stale_ms: 300,
            input_stale_ms: 500,
            perception_stale_ms: 1000,
            watchdog_ms: 300,
            agent_lost_release_ms: 1000,
            max_speed: 0.5,
            max_accel: 2.0,
            max_yaw_rate: 2.0,
        }
    }
}

/// A camera of the cell.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpec {
    /// Name (a bus key segment).
    pub name: String,
    /// Camera pose in the table frame (extrinsics): the optical frame (x
    /// right, y down, z forward).
    pub pose: Isometry3<f64>,
    /// Image width, pixels (the synthetic camera's, and the frame size
    /// tag-filter expects).
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Horizontal field of view of the ideal pinhole model, degrees.
    pub hfov_deg: f64,
    /// A calibration file (ROS `camera_info` or OpenCV YAML) replacing the
    /// ideal pinhole: focal lengths, principal point and lens distortion,
    /// for tag-filter and for the synthetic camera alike. A relative path
    /// is relative to the scenario file's directory ([`Scenario::load`]).
    pub intrinsics: Option<PathBuf>,
    /// The pan/tilt head the camera sits on, if any: then `pose` is the
    /// camera at the head's configured angles, and each frame's own angles
    /// (`bgbg.Frame` `pan_tilt`) say where it looked.
    pub head: Option<PanTiltHead>,
}

impl CameraSpec {
    /// Where a simulated camera looks from at `t_s` seconds of simulated
    /// time, and its head's angles then (rad; `None` for a fixed camera):
    /// what a synthetic frame taken then is rendered from and carries.
    #[must_use]
    pub fn at(&self, t_s: f64) -> (Isometry3<f64>, Option<[f64; 2]>) {
        match self.head {
            None => (self.pose, None),
            Some(head) => {
                let (pan, tilt) = head.angles_at(t_s);
                (head.camera_in_table(pan, tilt), Some([pan, tilt]))
            }
        }
    }
}

/// A pan/tilt head (the paper's RealSense sits on one): the chain
/// `table → base → pan about the base's z → tilt about the panned y →
/// camera`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanTiltHead {
    /// The head's base in the table frame.
    pub base: Isometry3<f64>,
    /// The camera's optical frame in the tilt link's frame.
    pub camera_in_tilt: Isometry3<f64>,
    /// The angles a simulated head holds (and a camera without angles in
    /// its frames is taken at), rad.
    pub pan: f64,
    /// See `pan`.
    pub tilt: f64,
    /// A simulated head that moves: it sweeps about `pan`, `tilt`
    /// ([`Self::angles_at`]); `None`: it holds them.
    pub sweep: Option<HeadSweep>,
}

/// A simulated head's sweep: `pan + pan_amplitude · sin(2π t / period_s)`
/// and the same for tilt, in phase (a head scanning to and fro).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadSweep {
    /// Pan amplitude, rad.
    pub pan_amplitude: f64,
    /// Tilt amplitude, rad.
    pub tilt_amplitude: f64,
    /// Period, s of simulated time.
    pub period_s: f64,
}

impl PanTiltHead {
    /// The head's angles `(pan, tilt)`, rad, at `t_s` seconds of simulated
    /// time: its configured angles, or along its sweep.
    #[must_use]
    pub fn angles_at(&self, t_s: f64) -> (f64, f64) {
        match self.sweep {
            None => (self.pan, self.tilt),
            Some(sw) => {
                let s = (std::f64::consts::TAU * t_s / sw.period_s).sin();
                (
                    self.pan + sw.pan_amplitude * s,
                    self.tilt + sw.tilt_amplitude * s,
                )
            }
        }
    }

    /// The camera's optical frame in the table frame at head angles
    /// `(pan, tilt)`, rad: `base · Rz(pan) · Ry(tilt) · camera_in_tilt`.
    #[must_use]
    pub fn camera_in_table(&self, pan: f64, tilt: f64) -> Isometry3<f64> {
        let pan = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pan);
        let tilt = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt);
        self.base
            * Isometry3::from_parts(nalgebra::Translation3::identity(), pan * tilt)
            * self.camera_in_tilt
    }
}

/// Default camera image size and field of view: 1280×720 (a mono8 frame of
/// 900 KiB, inside the bus's 1 MiB bound) and 70° (a RealSense D435's
/// colour camera is 69°, Intel's datasheet).
pub const DEFAULT_CAMERA: (u32, u32, f64) = (1280, 720, 70.0);

/// Most pixels of a camera frame: a mono8 frame travels on the bus in one
/// payload of at most [`bus::MAX_PAYLOAD`], less its header and fields.
pub const MAX_FRAME_PIXELS: u64 = bus::MAX_PAYLOAD as u64 - 64;

/// Height of the default cameras above the table, m.
pub const DEFAULT_CAMERA_HEIGHT: f64 = 1.5;

/// How much neighbouring default cameras' views overlap on the table, m:
/// a tag crossing the seam is whole in one of them.
pub const DEFAULT_CAMERA_OVERLAP: f64 = 0.15;

/// How far beyond where the parts' centres can be the default cameras see,
/// m: a tag's print and a margin.
pub const DEFAULT_CAMERA_MARGIN: f64 = 0.1;

/// The cameras of a scenario that names none: [`DEFAULT_CAMERA`]s
/// [`DEFAULT_CAMERA_HEIGHT`] above the table looking straight down, as few as
/// cover where the parts' centres can be (every goal, grown by the start
/// offsets of `randomise`) and [`DEFAULT_CAMERA_MARGIN`]. One camera, `top`,
/// above the table origin when it covers that; else a grid of them,
/// `top-r<row>c<col>`, overlapping by [`DEFAULT_CAMERA_OVERLAP`], their
/// images' long side along whichever table axis needs fewer cameras
/// (docs/perception.md).
#[must_use]
pub fn default_cameras(components: &[ComponentSpec], randomise: &Randomise) -> Vec<CameraSpec> {
    let (w_px, h_px, hfov) = DEFAULT_CAMERA;
    let along = 2.0 * DEFAULT_CAMERA_HEIGHT * (hfov.to_radians() / 2.0).tan();
    let across = along * f64::from(h_px) / f64::from(w_px);
    // A part is seen when one of its tags is: of two tags either side of
    // its centre one lies on the inward side of any edge, so the region
    // need only hold the parts' centres and a tag's print (and a margin).
    let reach = DEFAULT_CAMERA_MARGIN;
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for c in components {
        let g = c.goal.translation.vector;
        lo = lo.inf(&g);
        hi = hi.sup(&g);
    }
    let grow = Vector3::new(randomise.offset_x + reach, randomise.offset_y + reach, 0.0);
    let (lo, hi) = (lo - grow, hi + grow);
    let down = |x: f64, y: f64, turned: bool| {
        // Image x along table x (image y along −y), or turned a quarter.
        let yaw = if turned {
            std::f64::consts::FRAC_PI_2
        } else {
            0.0
        };
        Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, DEFAULT_CAMERA_HEIGHT),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                * nalgebra::UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        )
    };
    let camera = |name: String, pose: Isometry3<f64>| CameraSpec {
        name,
        width: w_px,
        height: h_px,
        hfov_deg: hfov,
        intrinsics: None,
        head: None,
        pose,
    };
    let finite = lo.iter().chain(hi.iter()).all(|v| v.is_finite());
    let fits_at_origin = lo.x >= -along / 2.0
        && hi.x <= along / 2.0
        && lo.y >= -across / 2.0
        && hi.y <= across / 2.0;
    if !finite || fits_at_origin {
        return vec![camera("top".into(), down(0.0, 0.0, false))];
    }
    // Cameras along a side of `extent` with views `view` wide.
    let count = |extent: f64, view: f64| -> usize {
        let n = ((extent - DEFAULT_CAMERA_OVERLAP) / (view - DEFAULT_CAMERA_OVERLAP)).ceil();
        // Bounded: a scenario's goals and offsets are metres, not kilometres.
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let n = n.clamp(1.0, 64.0) as usize;
        n
    };
    let (dx, dy) = (hi.x - lo.x, hi.y - lo.y);
    let plain = (count(dx, along), count(dy, across));
    let turned = (count(dx, across), count(dy, along));
    let (turn, (cols, rows), (view_x, view_y)) = if turned.0 * turned.1 < plain.0 * plain.1 {
        (true, turned, (across, along))
    } else {
        (false, plain, (along, across))
    };
    // Centres spread evenly so the views reach the region's edges.
    let centre = |lo: f64, extent: f64, view: f64, n: usize, i: usize| {
        if n == 1 {
            lo + extent / 2.0
        } else {
            #[allow(clippy::cast_precision_loss)]
            let step = (extent - view) / (n - 1) as f64;
            #[allow(clippy::cast_precision_loss)]
            let at = lo + view / 2.0 + step * i as f64;
            at
        }
    };
    let mut out = Vec::with_capacity(cols * rows);
    for r in 0..rows {
        for c in 0..cols {
            let x = centre(lo.x, dx, view_x, cols, c);
            let y = centre(lo.y, dy, view_y, rows, r);
            out.push(camera(format!("top-r{r}c{c}"), down(x, y, turn)));
        }
    }
    out
}

/// An AprilTag fixed to a component.
#[derive(Debug, Clone, PartialEq)]
pub struct TagSpec {
    /// Tag id.
    pub id: u32,
    /// The component carrying it.
    pub component: ComponentId,
    /// Tag pose in the component frame (the tag frame: x along the
    /// printed tag's columns, y up its rows, z out of its face).
    pub offset: Isometry3<f64>,
    /// Edge of the tag's black square, m (the printed tag with its white
    /// border is 10/8 of this for tag36h11).
    pub size: f64,
}

/// The default tag size of a component: the largest tag36h11 whose
/// printed square (white border included, 10/8 of the black square) fits
/// the narrower side of the top face.
#[must_use]
pub fn default_tag_size(c: &ComponentSpec) -> f64 {
    0.8 * c.size.x.min(c.size.y)
}

/// Simulated detection noise of the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectionNoise {
    /// Standard deviation of the position noise, m.
    pub position_m: f64,
    /// Standard deviation of the yaw noise, degrees.
    pub yaw_deg: f64,
    /// Probability that a tag is missed in a frame.
    pub dropout: f64,
    /// Delay between capture and publication, ms.
    pub latency_ms: u64,
}

impl Default for DetectionNoise {
    fn default() -> Self {
        Self {
            position_m: 0.0005,
            yaw_deg: 0.2,
            dropout: 0.05,
            latency_ms: 20,
        }
    }
}

/// Perception of the cell: cameras, tags, simulated noise.
#[derive(Debug, Clone, PartialEq)]
pub struct Perception {
    /// Cameras.
    pub cameras: Vec<CameraSpec>,
    /// Tags.
    pub tags: Vec<TagSpec>,
    /// Simulated detection noise.
    pub noise: DetectionNoise,
}

/// Randomisation of initial poses around the goals.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Randomise {
    /// Uniform offset in x in `[−offset_x, offset_x]`, m.
    pub offset_x: f64,
    /// Uniform offset in y in `[−offset_y, offset_y]`, m.
    pub offset_y: f64,
    /// Yaw uniform in `[−yaw_deg, yaw_deg]`, degrees.
    pub yaw_deg: f64,
    /// Attempts per component to find a collision-free, reachable pose.
    pub max_tries: u32,
}

impl Default for Randomise {
    fn default() -> Self {
        Self {
            offset_x: 0.0,
            offset_y: 0.0,
            yaw_deg: 0.0,
            max_tries: 1000,
        }
    }
}

/// A person moving a component at a given step.
#[derive(Debug, Clone, PartialEq)]
pub struct Disturbance {
    /// Simulation step at which it happens (before the planners tick).
    pub step: u32,
    /// The component moved.
    pub component: ComponentId,
    /// Where it is put.
    pub pose: Isometry3<f64>,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// Free text.
    pub description: String,
    /// Number of planner steps in a run.
    pub steps: u32,
    /// Planner parameters.
    pub planner: PlannerParams,
    /// Simulation parameters.
    pub sim: SimParams,
    /// Initial pose randomisation.
    pub randomise: Randomise,
    /// Components, indexed by [`ComponentId`].
    pub components: Vec<ComponentSpec>,
    /// Arms, indexed by [`ArmId`].
    pub arms: Vec<ArmSpec>,
    /// Scheduled disturbances, sorted by step.
    pub disturbances: Vec<Disturbance>,
    /// Rates, limits and timeouts of a running cell.
    pub runtime: RuntimeParams,
    /// Cameras and tags.
    pub perception: Perception,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPerception {
    #[serde(default)]
    camera: Vec<RawCamera>,
    #[serde(default)]
    tag: Vec<RawTag>,
    #[serde(default)]
    noise: DetectionNoise,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCamera {
    name: String,
    /// `[x, y, z, roll_deg, pitch_deg, yaw_deg]`; absent with a head.
    pose: Option<[f64; 6]>,
    head: Option<RawHead>,
    width: Option<u32>,
    height: Option<u32>,
    hfov_deg: Option<f64>,
    intrinsics: Option<PathBuf>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHead {
    /// `[x, y, z, roll_deg, pitch_deg, yaw_deg]` of the base in the table.
    base: [f64; 6],
    /// The same, of the camera's optical frame in the tilt link.
    camera_in_tilt: [f64; 6],
    #[serde(default)]
    pan_deg: f64,
    #[serde(default)]
    tilt_deg: f64,
    sweep: Option<RawSweep>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSweep {
    #[serde(default)]
    pan_deg: f64,
    #[serde(default)]
    tilt_deg: f64,
    period_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTag {
    id: u32,
    component: String,
    offset: [f64; 4],
    size: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    scenario: RawHeader,
    #[serde(default)]
    planner: PlannerParams,
    #[serde(default)]
    sim: SimParams,
    #[serde(default)]
    randomise: Randomise,
    #[serde(default)]
    component: Vec<RawComponent>,
    #[serde(default)]
    arm: Vec<RawArm>,
    #[serde(default)]
    disturbance: Vec<RawDisturbance>,
    #[serde(default)]
    runtime: RuntimeParams,
    #[serde(default)]
    perception: RawPerception,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHeader {
    name: String,
    #[serde(default)]
    description: String,
    steps: u32,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawComponent {
    name: String,
    kind: ComponentKind,
    size: [f64; 3],
    goal: [f64; 4],
    start: Option<[f64; 4]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArm {
    name: String,
    home: [f64; 4],
    workspace: RawWorkspace,
    reachable: Option<RawWorkspace>,
    mount: Option<RawMount>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMount {
    model: String,
    base: Vec<f64>,
}

/// The arm models a mount may name.
pub const ARM_MODELS: &[&str] = &["gen3-robotiq-2f85"];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWorkspace {
    min: [f64; 3],
    max: [f64; 3],
    reach_base: Option<[f64; 3]>,
    reach_radius: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDisturbance {
    step: u32,
    component: String,
    pose: [f64; 4],
}

struct Checker<'a> {
    origin: &'a str,
}

impl Checker<'_> {
    fn fail(&self, field: impl Into<String>, reason: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            origin: self.origin.to_owned(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    fn finite(&self, field: &str, values: &[f64]) -> Result<(), ScenarioError> {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(self.fail(field, "must contain only finite numbers"))
        }
    }

    fn positive(&self, field: &str, value: f64) -> Result<(), ScenarioError> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(self.fail(field, format!("must be a positive number (got {value})")))
        }
    }

    fn non_negative(&self, field: &str, value: f64) -> Result<(), ScenarioError> {
        if value.is_finite() && value >= 0.0 {
            Ok(())
        } else {
            Err(self.fail(
                field,
                format!("must be a non-negative number (got {value})"),
            ))
        }
    }

    fn pose(&self, field: &str, p: [f64; 4]) -> Result<Isometry3<f64>, ScenarioError> {
        self.finite(field, &p)?;
        Ok(table_pose(p[0], p[1], p[2], p[3].to_radians()))
    }

    /// `[x, y, z, yaw]` (a base standing upright) or `[x, y, z, roll,
    /// pitch, yaw]` (fixed axes, `Rz(yaw) Ry(pitch) Rx(roll)`, as URDF
    /// writes an origin), angles in degrees.
    fn mount_base(&self, field: &str, p: &[f64]) -> Result<Isometry3<f64>, ScenarioError> {
        self.finite(field, p)?;
        match *p {
            [x, y, z, yaw] => Ok(table_pose(x, y, z, yaw.to_radians())),
            [x, y, z, roll, pitch, yaw] => Ok(Isometry3::from_parts(
                nalgebra::Translation3::new(x, y, z),
                nalgebra::UnitQuaternion::from_euler_angles(
                    roll.to_radians(),
                    pitch.to_radians(),
                    yaw.to_radians(),
                ),
            )),
            _ => Err(self.fail(
                field,
                format!(
                    "has {} values: give [x, y, z, yaw] or [x, y, z, roll, pitch, yaw]",
                    p.len()
                ),
            )),
        }
    }

    fn workspace(&self, field: &str, raw: &RawWorkspace) -> Result<Workspace, ScenarioError> {
        let reach = match (raw.reach_base, raw.reach_radius) {
            (Some(base), Some(radius)) => Some(Reach {
                base: Vector3::from(base),
                radius,
            }),
            (None, None) => None,
            _ => return Err(self.fail(field, "needs both reach_base and reach_radius, or neither")),
        };
        let ws = Workspace {
            min: Vector3::from(raw.min),
            max: Vector3::from(raw.max),
            reach,
        };
        ws.validate().map_err(|e| self.fail(field, e.to_string()))?;
        Ok(ws)
    }

    fn planner(&self, p: &PlannerParams) -> Result<(), ScenarioError> {
        self.positive("planner.step_size", p.step_size)?;
        if p.step_size >= 0.5 {
            // 2 t_s ≥ 1 overshoots the quadratic goal loss (eq:goal) and diverges.
            return Err(self.fail("planner.step_size", "must be below 0.5 (2 t_s < 1)"));
        }
        self.positive("planner.contact_threshold", p.contact_threshold)?;
        self.positive("planner.goal_threshold", p.goal_threshold)?;
        self.positive("planner.release_threshold", p.release_threshold)?;
        if p.release_threshold > p.goal_threshold {
            return Err(self.fail(
                "planner.release_threshold",
                "must not exceed planner.goal_threshold",
            ));
        }
        if !(p.reopen_threshold.is_finite() && p.reopen_threshold >= p.goal_threshold) {
            return Err(self.fail(
                "planner.reopen_threshold",
                "must be finite and at least planner.goal_threshold",
            ));
        }
        self.non_negative("planner.pregrasp_height", p.pregrasp_height)?;
        self.positive("planner.pregrasp_switch", p.pregrasp_switch)?;
        self.non_negative("planner.preplace_height", p.preplace_height)?;
        self.positive("planner.preplace_switch", p.preplace_switch)?;
        self.positive("planner.contact_scale", p.contact_scale)?;
        self.positive("planner.barrier_weight", p.barrier_weight)?;
        self.positive("planner.max_translation", p.max_translation)?;
        self.positive("planner.max_rotation", p.max_rotation)?;
        self.non_negative("planner.workspace_margin", p.workspace_margin)?;
        self.non_negative("planner.handover_tolerance", p.handover_tolerance)?;
        if p.stall_ticks == 0 {
            return Err(self.fail("planner.stall_ticks", "must be at least 1"));
        }
        if !(p.repeat_cost.is_finite() && p.repeat_cost >= 1.0) {
            return Err(self.fail("planner.repeat_cost", "must be finite and at least 1"));
        }
        Ok(())
    }

    fn sim(&self, s: &SimParams) -> Result<(), ScenarioError> {
        self.finite("sim.table_height", &[s.table_height])?;
        self.non_negative("sim.contact_slop", s.contact_slop)?;
        self.positive("sim.substep_length", s.substep_length)?;
        self.positive("sim.grasp_threshold", s.grasp_threshold)?;
        self.non_negative("sim.grasp_yaw_tolerance_deg", s.grasp_yaw_tolerance_deg)?;
        if s.grasp_yaw_tolerance_deg > 45.0 {
            return Err(self.fail(
                "sim.grasp_yaw_tolerance_deg",
                "must not exceed 45 (a gripper does not turn a part further into line)",
            ));
        }
        self.positive("sim.slip_distance", s.slip_distance)?;
        if !s.hand_size.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(self.fail("sim.hand_size", "must be three positive numbers"));
        }
        self.non_negative("sim.hand_clearance", s.hand_clearance)
    }

    /// With gravity, every goal must rest on the table or on other goals:
    /// a part released at a goal in the air would fall.
    fn goals_supported(
        &self,
        s: &SimParams,
        components: &[ComponentSpec],
    ) -> Result<(), ScenarioError> {
        if !s.gravity {
            return Ok(());
        }
        let supports = crate::support::goal_supports(components, s.contact_slop);
        for (c, under) in components.iter().zip(&supports) {
            let bottom = c.goal.translation.vector.z - c.half_extents().z;
            let gap = bottom - s.table_height;
            if under.is_empty() && gap.abs() > s.contact_slop {
                return Err(self.fail(
                    format!("component[{}].goal", c.id.0),
                    format!(
                        "(`{}`) has its bottom {gap:.4} m from the table and rests on no other \
                         goal: with sim.gravity a part released there would fall",
                        c.name
                    ),
                ));
            }
        }
        Ok(())
    }

    fn runtime(&self, r: &RuntimeParams) -> Result<(), ScenarioError> {
        self.positive("runtime.tick_hz", r.tick_hz)?;
        self.positive("runtime.snapshot_hz", r.snapshot_hz)?;
        self.positive("runtime.control_hz", r.control_hz)?;
        self.positive("runtime.camera_hz", r.camera_hz)?;
        self.positive("runtime.max_speed", r.max_speed)?;
        self.positive("runtime.max_accel", r.max_accel)?;
        self.positive("runtime.max_yaw_rate", r.max_yaw_rate)?;
        for (field, v) in [
            ("runtime.peer_stale_ms", r.peer_stale_ms),
            ("runtime.input_stale_ms", r.input_stale_ms),
            ("runtime.perception_stale_ms", r.perception_stale_ms),
            ("runtime.watchdog_ms", r.watchdog_ms),
        ] {
            if v == 0 {
                return Err(self.fail(field, "must be at least 1"));
            }
        }
        Ok(())
    }

    /// Settings that are each valid but cannot work together; the error names both fields.
    fn together(
        &self,
        p: &PlannerParams,
        s: &SimParams,
        r: &RuntimeParams,
    ) -> Result<(), ScenarioError> {
        if p.contact_threshold > s.grasp_threshold {
            // The planner closes the gripper at P = 1 (eq:contact_dynamics) and waits in the
            // grasp phase; a simulator that grants grasps only closer would never grant it.
            return Err(self.fail(
                "planner.contact_threshold",
                format!(
                    "({}) must not exceed sim.grasp_threshold ({}): the planner would close the \
                     gripper where the simulator grants no grasp, and wait there",
                    p.contact_threshold, s.grasp_threshold
                ),
            ));
        }
        // Each staleness limit must outlast the period of the stream it watches, or every
        // input would count as stale between two messages.
        for (field, limit_ms, rate_field, hz) in [
            (
                "runtime.watchdog_ms",
                r.watchdog_ms,
                "runtime.tick_hz",
                r.tick_hz,
            ),
            (
                "runtime.peer_stale_ms",
                r.peer_stale_ms,
                "runtime.tick_hz",
                r.tick_hz,
            ),
            (
                "runtime.input_stale_ms",
                r.input_stale_ms,
                "runtime.snapshot_hz",
                r.snapshot_hz,
            ),
            (
                "runtime.perception_stale_ms",
                r.perception_stale_ms,
                "runtime.camera_hz",
                r.camera_hz,
            ),
        ] {
            let period_ms = 1000.0 / hz;
            // Limits are whole milliseconds; the cast is exact for any sane value.
            #[allow(clippy::cast_precision_loss)]
            let limit = limit_ms as f64;
            if limit <= period_ms {
                return Err(self.fail(
                    field,
                    format!(
                        "({limit_ms} ms) must be longer than one period of {rate_field} \
                         ({period_ms:.1} ms at {hz} Hz): every message would be stale before the next"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn perception(
        &self,
        raw: &RawPerception,
        components: &[ComponentSpec],
        randomise: &Randomise,
    ) -> Result<Perception, ScenarioError> {
        let n = &raw.noise;
        self.non_negative("perception.noise.position_m", n.position_m)?;
        self.non_negative("perception.noise.yaw_deg", n.yaw_deg)?;
        if !(0.0..1.0).contains(&n.dropout) {
            return Err(self.fail("perception.noise.dropout", "must be in [0, 1)"));
        }
        let mut cameras = Vec::new();
        for (i, c) in raw.camera.iter().enumerate() {
            let field = format!("perception.camera[{i}]");
            let ok = !c.name.is_empty()
                && c.name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_');
            if !ok {
                return Err(self.fail(
                    format!("{field}.name"),
                    "must be non-empty ASCII letters, digits, '-' or '_'",
                ));
            }
            let (pose, head) = match (&c.pose, &c.head) {
                (Some(pose), None) => (self.mount_base(&format!("{field}.pose"), pose)?, None),
                (None, Some(h)) => {
                    let base = self.mount_base(&format!("{field}.head.base"), &h.base)?;
                    let camera_in_tilt = self
                        .mount_base(&format!("{field}.head.camera_in_tilt"), &h.camera_in_tilt)?;
                    self.finite(&format!("{field}.head"), &[h.pan_deg, h.tilt_deg])?;
                    if h.pan_deg.abs() > 360.0 || h.tilt_deg.abs() > 180.0 {
                        return Err(self.fail(
                            format!("{field}.head"),
                            "pan_deg must be within ±360 and tilt_deg within ±180",
                        ));
                    }
                    let sweep = match &h.sweep {
                        None => None,
                        Some(sw) => {
                            let at = format!("{field}.head.sweep");
                            self.finite(&at, &[sw.pan_deg, sw.tilt_deg, sw.period_s])?;
                            let ok = (0.0..=180.0).contains(&sw.pan_deg)
                                && (0.0..=90.0).contains(&sw.tilt_deg)
                                && h.pan_deg.abs() + sw.pan_deg <= 360.0
                                && h.tilt_deg.abs() + sw.tilt_deg <= 180.0
                                && sw.period_s >= 0.1;
                            if !ok {
                                return Err(self.fail(
                                    at,
                                    "pan_deg within 0..=180 and tilt_deg within 0..=90 (the \
                                     swept angles staying within ±360 and ±180), period_s at \
                                     least 0.1",
                                ));
                            }
                            Some(HeadSweep {
                                pan_amplitude: sw.pan_deg.to_radians(),
                                tilt_amplitude: sw.tilt_deg.to_radians(),
                                period_s: sw.period_s,
                            })
                        }
                    };
                    let head = PanTiltHead {
                        base,
                        camera_in_tilt,
                        pan: h.pan_deg.to_radians(),
                        tilt: h.tilt_deg.to_radians(),
                        sweep,
                    };
                    (head.camera_in_table(head.pan, head.tilt), Some(head))
                }
                (Some(_), Some(_)) => {
                    return Err(self.fail(
                        format!("{field}.pose"),
                        "a camera on a head has no fixed pose: give `pose` or `[head]`, not both",
                    ));
                }
                (None, None) => {
                    return Err(self.fail(format!("{field}.pose"), "missing (or give a `[head]`)"));
                }
            };
            let (width, height) = (
                c.width.unwrap_or(DEFAULT_CAMERA.0),
                c.height.unwrap_or(DEFAULT_CAMERA.1),
            );
            let hfov_deg = c.hfov_deg.unwrap_or(DEFAULT_CAMERA.2);
            // A mono8 frame must fit the bus's 1 MiB payload bound (its
            // 5-byte header and a few bytes of fields included).
            if width == 0 || height == 0 || u64::from(width) * u64::from(height) > MAX_FRAME_PIXELS
            {
                return Err(self.fail(
                    format!("{field}.width"),
                    format!(
                        "{width}×{height}: a frame must have 1 to {MAX_FRAME_PIXELS} pixels \
                         (a mono8 frame on the bus is at most 1 MiB; 1280×800 fits)"
                    ),
                ));
            }
            if !(hfov_deg.is_finite() && hfov_deg > 1.0 && hfov_deg < 170.0) {
                return Err(self.fail(format!("{field}.hfov_deg"), "must be in (1, 170)"));
            }
            if c.intrinsics
                .as_ref()
                .is_some_and(|p| p.as_os_str().is_empty())
            {
                return Err(self.fail(format!("{field}.intrinsics"), "must name a file"));
            }
            cameras.push(CameraSpec {
                name: c.name.clone(),
                width,
                height,
                hfov_deg,
                intrinsics: c.intrinsics.clone(),
                head,
                pose,
            });
        }
        if cameras.is_empty() {
            cameras = default_cameras(components, randomise);
        }
        let mut tags = Vec::new();
        let mut ids = HashSet::new();
        for (i, t) in raw.tag.iter().enumerate() {
            let field = format!("perception.tag[{i}]");
            let Some(c) = components.iter().find(|c| c.name == t.component) else {
                return Err(self.fail(
                    format!("{field}.component"),
                    format!("names no component: `{}`", t.component),
                ));
            };
            if !ids.insert(t.id) {
                return Err(self.fail(
                    format!("{field}.id"),
                    format!("tag id {} is used twice", t.id),
                ));
            }
            let size = match t.size {
                Some(s) => {
                    self.positive(&format!("{field}.size"), s)?;
                    s
                }
                None => default_tag_size(c),
            };
            tags.push(TagSpec {
                id: t.id,
                component: c.id,
                offset: self.pose(&format!("{field}.offset"), t.offset)?,
                size,
            });
        }
        if tags.is_empty() {
            // Default: tags on the top face; beams carry two (at ±¼ length),
            // pins one. Ids count up in component order.
            let mut id = 0u32;
            for c in components {
                let top = c.size.z / 2.0;
                let offsets: Vec<f64> = match c.kind {
                    ComponentKind::Beam => vec![-c.size.x / 4.0, c.size.x / 4.0],
                    ComponentKind::Pin => vec![0.0],
                };
                for dx in offsets {
                    tags.push(TagSpec {
                        id,
                        component: c.id,
                        offset: table_pose(dx, 0.0, top, 0.0),
                        size: default_tag_size(c),
                    });
                    id += 1;
                }
            }
        }
        Ok(Perception {
            cameras,
            tags,
            noise: raw.noise,
        })
    }

    fn randomise(&self, r: &Randomise) -> Result<(), ScenarioError> {
        self.non_negative("randomise.offset_x", r.offset_x)?;
        self.non_negative("randomise.offset_y", r.offset_y)?;
        self.non_negative("randomise.yaw_deg", r.yaw_deg)?;
        if r.yaw_deg > 180.0 {
            return Err(self.fail("randomise.yaw_deg", "must be at most 180"));
        }
        if r.max_tries == 0 {
            return Err(self.fail("randomise.max_tries", "must be at least 1"));
        }
        Ok(())
    }
}

impl Scenario {
    /// Load and validate a scenario file.
    ///
    /// # Errors
    /// [`ScenarioError`] when the file cannot be read, parsed or validated.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|error| ScenarioError::Io {
            path: path.to_owned(),
            error,
        })?;
        let mut scenario = Self::parse(&text, &path.display().to_string())?;
        // Calibration files named relative to the scenario file.
        let dir = path.parent().unwrap_or_else(|| Path::new(""));
        for camera in &mut scenario.perception.cameras {
            if let Some(file) = camera.intrinsics.as_mut() {
                if file.is_relative() {
                    *file = dir.join(&*file);
                }
            }
        }
        Ok(scenario)
    }

    /// Parse and validate scenario text; `origin` names it in errors.
    ///
    /// # Errors
    /// [`ScenarioError::Parse`] or [`ScenarioError::Invalid`].
    pub fn parse(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let raw: RawFile = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        Self::from_raw(raw, origin)
    }

    fn from_raw(raw: RawFile, origin: &str) -> Result<Self, ScenarioError> {
        let ck = Checker { origin };
        if raw.scenario.name.trim().is_empty() {
            return Err(ck.fail("scenario.name", "must not be empty"));
        }
        if raw.scenario.steps == 0 {
            return Err(ck.fail("scenario.steps", "must be at least 1"));
        }
        ck.planner(&raw.planner)?;
        ck.sim(&raw.sim)?;
        ck.randomise(&raw.randomise)?;

        if raw.component.is_empty() {
            return Err(ck.fail("component", "at least one [[component]] is required"));
        }
        if raw.component.len() > usize::from(u16::MAX) {
            return Err(ck.fail("component", "too many components"));
        }
        let mut names = HashSet::new();
        let mut components = Vec::with_capacity(raw.component.len());
        for (i, c) in raw.component.iter().enumerate() {
            let field = |f: &str| format!("component[{i}].{f}");
            if c.name.trim().is_empty() {
                return Err(ck.fail(field("name"), "must not be empty"));
            }
            if !names.insert(c.name.clone()) {
                return Err(ck.fail(field("name"), format!("`{}` is used twice", c.name)));
            }
            for (axis, v) in c.size.iter().enumerate() {
                if !(v.is_finite() && *v > 0.0) {
                    return Err(ck.fail(
                        field("size"),
                        format!("must be three positive numbers (entry {axis} is {v})"),
                    ));
                }
            }
            let goal = ck.pose(&field("goal"), c.goal)?;
            let start = c.start.map(|s| ck.pose(&field("start"), s)).transpose()?;
            components.push(ComponentSpec {
                id: ComponentId(u16::try_from(i).map_err(|_| ck.fail("component", "too many"))?),
                name: c.name.clone(),
                kind: c.kind,
                size: Vector3::from(c.size),
                goal,
                start,
            });
        }

        if raw.arm.is_empty() {
            return Err(ck.fail("arm", "at least one [[arm]] is required"));
        }
        let mut arm_names = HashSet::new();
        let mut arms = Vec::with_capacity(raw.arm.len());
        for (i, a) in raw.arm.iter().enumerate() {
            let field = |f: &str| format!("arm[{i}].{f}");
            let name_ok = !a.name.is_empty()
                && a.name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_');
            if !name_ok {
                // Arm names become zenoh key segments: keep them plain.
                return Err(ck.fail(
                    field("name"),
                    "must be non-empty ASCII letters, digits, '-' or '_'",
                ));
            }
            if !arm_names.insert(a.name.clone()) {
                return Err(ck.fail(field("name"), format!("`{}` is used twice", a.name)));
            }
            let home = ck.pose(&field("home"), a.home)?;
            let workspace = ck.workspace(&field("workspace"), &a.workspace)?;
            let reachable = match &a.reachable {
                Some(r) => ck.workspace(&field("reachable"), r)?,
                None => workspace,
            };
            if !workspace.contains(&home.translation.vector, 0.0) {
                return Err(ck.fail(field("home"), "must lie inside the arm's workspace"));
            }
            let mount = match &a.mount {
                None => None,
                Some(m) => {
                    if !ARM_MODELS.contains(&m.model.as_str()) {
                        return Err(ck.fail(
                            field("mount.model"),
                            format!(
                                "names no known arm model: `{}` (known: {})",
                                m.model,
                                ARM_MODELS.join(", ")
                            ),
                        ));
                    }
                    Some(ArmMount {
                        model: m.model.clone(),
                        base: ck.mount_base(&field("mount.base"), &m.base)?,
                    })
                }
            };
            arms.push(ArmSpec {
                id: ArmId(u16::try_from(i).map_err(|_| ck.fail("arm", "too many"))?),
                name: a.name.clone(),
                home,
                workspace,
                reachable,
                mount,
            });
        }

        let mut disturbances = Vec::with_capacity(raw.disturbance.len());
        for (i, d) in raw.disturbance.iter().enumerate() {
            let field = |f: &str| format!("disturbance[{i}].{f}");
            let Some(spec) = components.iter().find(|c| c.name == d.component) else {
                return Err(ck.fail(
                    field("component"),
                    format!("names no component: `{}`", d.component),
                ));
            };
            if d.step >= raw.scenario.steps {
                return Err(ck.fail(field("step"), "must be below scenario.steps"));
            }
            disturbances.push(Disturbance {
                step: d.step,
                component: spec.id,
                pose: ck.pose(&field("pose"), d.pose)?,
            });
        }
        disturbances.sort_by_key(|d| d.step);
        ck.runtime(&raw.runtime)?;
        ck.together(&raw.planner, &raw.sim, &raw.runtime)?;
        ck.goals_supported(&raw.sim, &components)?;
        let perception = ck.perception(&raw.perception, &components, &raw.randomise)?;

        Ok(Self {
            name: raw.scenario.name,
            description: raw.scenario.description,
            steps: raw.scenario.steps,
            planner: raw.planner,
            sim: raw.sim,
            randomise: raw.randomise,
            components,
            arms,
            disturbances,
            runtime: raw.runtime,
            perception,
        })
    }

    /// This scenario with the simulator's gravity and/or hand collider
    /// turned on (a command-line override; `false` leaves a setting as the
    /// file has it), checked as a file saying so would be.
    ///
    /// # Errors
    /// [`ScenarioError::Invalid`] when gravity is asked for and a goal
    /// rests on nothing.
    pub fn with_table_physics(
        mut self,
        gravity: bool,
        hand_collider: bool,
    ) -> Result<Self, ScenarioError> {
        self.sim.gravity |= gravity;
        self.sim.hand_collider |= hand_collider;
        let origin = format!("{} (with --gravity)", self.name);
        Checker { origin: &origin }.goals_supported(&self.sim, &self.components)?;
        Ok(self)
    }

    /// The component with this name.
    #[must_use]
    pub fn component_by_name(&self, name: &str) -> Option<&ComponentSpec> {
        self.components.iter().find(|c| c.name == name)
    }

    /// The arm with this name.
    #[must_use]
    pub fn arm_by_name(&self, name: &str) -> Option<&ArmSpec> {
        self.arms.iter().find(|a| a.name == name)
    }

    /// Load a scenario for the process of one arm (agent, bridge).
    ///
    /// # Errors
    /// What [`Scenario::load`] returns, or [`ScenarioError::UnknownArm`].
    pub fn load_for_arm(path: &Path, arm: &str) -> Result<(Self, ArmSpec), ScenarioError> {
        let scenario = Self::load(path)?;
        let Some(spec) = scenario.arm_by_name(arm).cloned() else {
            return Err(ScenarioError::UnknownArm {
                origin: path.display().to_string(),
                arm: arm.to_owned(),
                known: scenario
                    .arms
                    .iter()
                    .map(|a| a.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        };
        Ok((scenario, spec))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
[scenario]
name = "t"
steps = 10

[[component]]
name = "b"
kind = "beam"
size = [0.5, 0.042, 0.042]
goal = [0.0, 0.0, 0.021, 0.0]

[[arm]]
name = "left"
home = [0.0, 0.0, 0.3, 0.0]
[arm.workspace]
min = [-1.0, -1.0, 0.0]
max = [1.0, 1.0, 0.6]
"#;

    fn field_of(text: &str) -> String {
        match Scenario::parse(text, "<test>") {
            Err(e) => e
                .field()
                .map(str::to_owned)
                .unwrap_or_else(|| e.to_string()),
            Ok(_) => panic!("accepted an invalid scenario"),
        }
    }

    #[test]
    fn tags_have_a_size_by_default_and_a_bad_one_is_refused() {
        let s = Scenario::parse(MINIMAL, "<test>").expect("parses");
        let tags = &s.perception.tags;
        assert_eq!(tags.len(), 2, "a beam carries two tags");
        assert!(tags.iter().all(|t| (t.size - 0.8 * 0.042).abs() < 1e-12));
        let with = |size: &str| {
            format!(
                "{MINIMAL}\n[[perception.tag]]\nid = 4\ncomponent = \"b\"\noffset = [0.1, 0.0, 0.021, 0.0]\n{size}"
            )
        };
        let s = Scenario::parse(&with("size = 0.03\n"), "<test>").expect("parses");
        assert_eq!(s.perception.tags[0].size, 0.03);
        assert_eq!(field_of(&with("size = 0.0\n")), "perception.tag[0].size");
        assert_eq!(field_of(&with("size = nan\n")), "perception.tag[0].size");
        let camera = |w: u32, h: u32| {
            format!("{MINIMAL}\n[[perception.camera]]\nname = \"c\"\npose = [0, 0, 1.5, 180, 0, 0]\nwidth = {w}\nheight = {h}\n")
        };
        assert!(Scenario::parse(&camera(1280, 800), "<test>").is_ok());
        assert_eq!(field_of(&camera(1920, 1080)), "perception.camera[0].width");
        assert_eq!(field_of(&camera(0, 720)), "perception.camera[0].width");
        // The largest frame the scenario allows does travel on the bus.
        let frame = bus::Frame {
            seq: u64::MAX,
            stamp_us: u64::MAX,
            width: 1,
            height: u32::try_from(MAX_FRAME_PIXELS).expect("fits"),
            pan_tilt: Some([1.0, 1.0]),
            pixels: vec![7; usize::try_from(MAX_FRAME_PIXELS).expect("fits")],
        };
        let bytes = bus::encode(&frame).expect("fits the bound");
        assert_eq!(bus::decode::<bus::Frame>(&bytes).expect("decodes"), frame);
    }

    #[test]
    fn without_cameras_a_scenario_gets_as_many_as_see_where_its_parts_can_be() {
        // Parts start at their goals: the one camera above the origin, as
        // before there was a rig.
        let one = Scenario::parse(MINIMAL, "<test>").expect("parses");
        let top = &one.perception.cameras;
        assert_eq!(top.len(), 1);
        assert_eq!(top[0].name, "top");
        let old_default = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 1.5),
            nalgebra::UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        assert!((top[0].pose.to_homogeneous() - old_default.to_homogeneous()).norm() < 1e-12);
        // The paper's square: parts up to 1 m from their goals.
        let square = Scenario::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/square.toml"
        )))
        .expect("square");
        let rig = &square.perception.cameras;
        assert_eq!(
            rig.len(),
            6,
            "{:?}",
            rig.iter().map(|c| &c.name).collect::<Vec<_>>()
        );
        // Each looks straight down from the default height; every point
        // where a part's centre can start is inside some camera's view by
        // half the overlap (a looking-down pinhole: the view is a rectangle).
        let (w, h, hfov) = DEFAULT_CAMERA;
        let along = 2.0 * DEFAULT_CAMERA_HEIGHT * (hfov.to_radians() / 2.0).tan();
        let across = along * f64::from(h) / f64::from(w);
        for c in rig {
            let down = c.pose.rotation * Vector3::z();
            assert!(
                (down + Vector3::z()).norm() < 1e-12,
                "{} looks down",
                c.name
            );
            assert!((c.pose.translation.z - DEFAULT_CAMERA_HEIGHT).abs() < 1e-12);
        }
        let r = square.randomise;
        let seen = |x: f64, y: f64| {
            rig.iter().any(|c| {
                let image_x = c.pose.rotation * Vector3::x();
                let d = Vector3::new(x, y, 0.0) - c.pose.translation.vector;
                let u = d.dot(&image_x);
                let v = d.dot(&(c.pose.rotation * Vector3::y()));
                u.abs() <= along / 2.0 - DEFAULT_CAMERA_OVERLAP / 2.0 + 1e-9
                    && v.abs() <= across / 2.0 - DEFAULT_CAMERA_OVERLAP / 2.0 + 1e-9
            })
        };
        for comp in &square.components {
            let g = comp.goal.translation.vector;
            for i in 0..=20 {
                for j in 0..=20 {
                    let x = g.x - r.offset_x + 2.0 * r.offset_x * f64::from(i) / 20.0;
                    let y = g.y - r.offset_y + 2.0 * r.offset_y * f64::from(j) / 20.0;
                    assert!(seen(x, y), "({x:.2}, {y:.2}), around {}", comp.name);
                }
            }
        }
    }

    #[test]
    fn a_camera_on_a_pan_tilt_head_is_posed_by_the_head_at_its_angles() {
        let head = "[perception.camera.head]\nbase = [0.1, 0.2, 1.4, 0, 0, 90]\ncamera_in_tilt = [0.0, 0.0, 0.05, 180, 0, 0]\npan_deg = 20\ntilt_deg = -10\n";
        let with = |pose: &str, head: &str| {
            format!("{MINIMAL}\n[[perception.camera]]\nname = \"c\"\n{pose}{head}")
        };
        let s = Scenario::parse(&with("", head), "<test>").expect("parses");
        let c = &s.perception.cameras[0];
        let h = c.head.expect("head");
        assert!((h.pan - 20f64.to_radians()).abs() < 1e-12);
        assert!((h.tilt + 10f64.to_radians()).abs() < 1e-12);
        assert_eq!(c.pose, h.camera_in_table(h.pan, h.tilt));
        // At zero angles the camera is the base times its mount.
        let zero = h.camera_in_table(0.0, 0.0);
        assert!(
            ((h.base * h.camera_in_tilt).translation.vector - zero.translation.vector).norm()
                < 1e-12
        );
        // Panning turns the camera's offset about the base's z axis.
        let quarter = h.camera_in_table(std::f64::consts::FRAC_PI_2, 0.0);
        assert!((quarter.translation.vector - h.base.translation.vector).norm() < 0.05 + 1e-9);
        let pose = "pose = [0, 0, 1.5, 180, 0, 0]\n";
        assert_eq!(field_of(&with(pose, head)), "perception.camera[0].pose");
        assert_eq!(field_of(&with("", "")), "perception.camera[0].pose");
        assert_eq!(
            field_of(&with("", &head.replace("tilt_deg = -10", "tilt_deg = 190"))),
            "perception.camera[0].head"
        );
        assert_eq!(
            field_of(&with("", &head.replace("pan_deg = 20", "pan_deg = nan"))),
            "perception.camera[0].head"
        );
        assert!(h.sweep.is_none());
        assert_eq!(h.angles_at(12.3), (h.pan, h.tilt));
        // A sweeping head: ±6° of pan and ±2° of tilt about its angles, in 8 s.
        let sweeping = format!(
            "{head}[perception.camera.head.sweep]\npan_deg = 6\ntilt_deg = 2\nperiod_s = 8\n"
        );
        let swept = Scenario::parse(&with("", &sweeping), "<test>").expect("parses");
        let h = swept.perception.cameras[0].head.expect("head");
        let at = |t: f64| {
            let (p, t) = h.angles_at(t);
            (p.to_degrees(), t.to_degrees())
        };
        let close =
            |(a, b): (f64, f64), (c, d): (f64, f64)| (a - c).abs() < 1e-9 && (b - d).abs() < 1e-9;
        assert!(close(at(0.0), (20.0, -10.0)));
        assert!(close(at(2.0), (26.0, -8.0)));
        assert!(close(at(6.0), (14.0, -12.0)));
        assert!(close(at(8.0), (20.0, -10.0)));
        // The camera is where its head points then, and says so.
        let camera = &swept.perception.cameras[0];
        let (looking_from, angles) = camera.at(2.0);
        let [pan, tilt] = angles.expect("a head's angles");
        assert!(close((pan.to_degrees(), tilt.to_degrees()), (26.0, -8.0)));
        assert_eq!(looking_from, h.camera_in_table(pan, tilt));
        assert_ne!(looking_from, camera.pose);
        assert_eq!(camera.at(0.0).0, camera.pose);
        for bad in [
            "pan_deg = -1",
            "period_s = 0",
            "tilt_deg = 91",
            "pan_deg = nan",
        ] {
            let key = bad.split(' ').next().unwrap_or_default();
            let line = sweeping
                .lines()
                .filter(|l| !l.starts_with(key))
                .collect::<Vec<_>>()
                .join("\n");
            assert_eq!(
                field_of(&with("", &format!("{line}\n{bad}\n"))),
                "perception.camera[0].head.sweep",
                "{bad}"
            );
        }
        assert!(Scenario::parse(&with(pose, ""), "<test>")
            .expect("fixed")
            .perception
            .cameras[0]
            .head
            .is_none());
    }

    #[test]
    fn a_cameras_calibration_file_is_found_next_to_the_scenario() {
        let camera = |file: &str| {
            format!("{MINIMAL}\n[[perception.camera]]\nname = \"c\"\npose = [0, 0, 1.5, 180, 0, 0]\nintrinsics = \"{file}\"\n")
        };
        let dir = std::env::temp_dir().join(format!("bgbg-calib-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("cell.toml");
        std::fs::write(&path, camera("calib/top.yaml")).expect("write");
        let s = Scenario::load(&path).expect("loads");
        assert_eq!(
            s.perception.cameras[0].intrinsics.as_deref(),
            Some(dir.join("calib/top.yaml").as_path())
        );
        std::fs::write(&path, camera("/etc/top.yaml")).expect("write");
        let s = Scenario::load(&path).expect("loads");
        assert_eq!(
            s.perception.cameras[0].intrinsics.as_deref(),
            Some(Path::new("/etc/top.yaml"))
        );
        let _ = std::fs::remove_dir_all(&dir);
        // From text alone a relative name is kept as written.
        let s = Scenario::parse(&camera("top.yaml"), "<test>").expect("parses");
        assert_eq!(
            s.perception.cameras[0].intrinsics.as_deref(),
            Some(Path::new("top.yaml"))
        );
        assert_eq!(field_of(&camera("")), "perception.camera[0].intrinsics");
        assert_eq!(
            Scenario::parse(MINIMAL, "<test>")
                .expect("parses")
                .perception
                .cameras[0]
                .intrinsics,
            None
        );
    }

    #[test]
    fn minimal_scenario_parses_with_defaults() {
        let s = Scenario::parse(MINIMAL, "<test>").expect("valid");
        assert_eq!(s.components.len(), 1);
        assert_eq!(s.planner, PlannerParams::default());
        assert_eq!(s.arms[0].reachable, s.arms[0].workspace);
    }

    #[test]
    fn bad_values_are_rejected_with_the_field_named() {
        assert_eq!(
            field_of(&MINIMAL.replace("[0.5, 0.042", "[-0.5, 0.042")),
            "component[0].size"
        );
        assert_eq!(
            field_of(&MINIMAL.replace("steps = 10", "steps = 0")),
            "scenario.steps"
        );
        assert_eq!(
            field_of(&MINIMAL.replace("max = [1.0, 1.0, 0.6]", "max = [1.0, -2.0, 0.6]")),
            "arm[0].workspace"
        );
        assert_eq!(
            field_of(&MINIMAL.replace("home = [0.0, 0.0, 0.3", "home = [5.0, 0.0, 0.3")),
            "arm[0].home"
        );
        assert_eq!(
            field_of(&format!("{MINIMAL}\n[planner]\nstep_size = 0.7\n")),
            "planner.step_size"
        );
        assert_eq!(
            field_of(&format!(
                "{MINIMAL}\n[[disturbance]]\nstep = 3\ncomponent = \"nope\"\npose = [0.0, 0.0, 0.0, 0.0]\n"
            )),
            "disturbance[0].component"
        );
    }

    #[test]
    fn with_gravity_a_goal_must_rest_on_the_table_or_on_other_goals() {
        let square = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/square.toml"),
        )
        .expect("square.toml");
        // The square's beams float 2 cm over the table: fine without
        // gravity, refused with it, from the file or from the override.
        let s = Scenario::parse(&square, "square").expect("valid without gravity");
        let e = s
            .clone()
            .with_table_physics(true, false)
            .expect_err("floating goals");
        assert_eq!(e.field(), Some("component[0].goal"), "{e}");
        assert!(e.to_string().contains("beam1"), "{e}");
        assert_eq!(
            field_of(&format!("{square}\n[sim]\ngravity = true\n")),
            "component[0].goal"
        );
        // The hand collider alone needs nothing of the goals.
        assert!(s.with_table_physics(false, true).is_ok());
        // Goals on the table: accepted (pins on beam ends: support.rs).
        let stacked = format!("{MINIMAL}\n[sim]\ngravity = true\n");
        assert!(Scenario::parse(&stacked, "<test>").is_ok(), "{stacked}");
        assert_eq!(
            field_of(&format!("{MINIMAL}\n[sim]\nhand_size = [0.1, 0.0, 0.1]\n")),
            "sim.hand_size"
        );
        for bad in ["-1.0", "46.0", "nan"] {
            assert_eq!(
                field_of(&format!(
                    "{MINIMAL}\n[sim]\ngrasp_yaw_tolerance_deg = {bad}\n"
                )),
                "sim.grasp_yaw_tolerance_deg",
                "{bad}"
            );
        }
        let tolerant = format!("{MINIMAL}\n[sim]\ngrasp_yaw_tolerance_deg = 5.0\n");
        assert!(Scenario::parse(&tolerant, "<test>").is_ok());
    }

    #[test]
    fn a_repeat_cost_below_one_or_not_finite_is_rejected() {
        for bad in ["0.5", "nan", "inf", "-2.0"] {
            assert_eq!(
                field_of(&format!("{MINIMAL}\n[planner]\nrepeat_cost = {bad}\n")),
                "planner.repeat_cost",
                "{bad}"
            );
        }
        for good in ["1.0", "4.0"] {
            let text = format!("{MINIMAL}\n[planner]\nrepeat_cost = {good}\n");
            assert!(Scenario::parse(&text, "<test>").is_ok(), "{good}");
        }
    }

    #[test]
    fn settings_that_cannot_work_together_are_rejected_naming_both_fields() {
        let err = |extra: &str| {
            Scenario::parse(&format!("{MINIMAL}\n{extra}"), "<test>")
                .expect_err("incompatible settings")
                .to_string()
        };
        // The planner would close where the simulator grants no grasp.
        let e = err("[planner]\ncontact_threshold = 2e-4\n[sim]\ngrasp_threshold = 1e-4\n");
        assert!(
            e.contains("planner.contact_threshold") && e.contains("sim.grasp_threshold"),
            "{e}"
        );
        // Equal thresholds work together, and so does a tighter planner.
        for planner in ["1e-4", "5e-5"] {
            let ok = format!(
                "{MINIMAL}\n[planner]\ncontact_threshold = {planner}\n[sim]\ngrasp_threshold = 1e-4\n"
            );
            assert!(Scenario::parse(&ok, "<test>").is_ok(), "{planner}");
        }
        // A watchdog shorter than the interval between targets halts the hand between any two.
        let e = err("[runtime]\ntick_hz = 5.0\nwatchdog_ms = 150\n");
        assert!(
            e.contains("runtime.watchdog_ms") && e.contains("runtime.tick_hz"),
            "{e}"
        );
        let e = err("[runtime]\ncamera_hz = 0.5\n");
        assert!(
            e.contains("runtime.perception_stale_ms") && e.contains("runtime.camera_hz"),
            "{e}"
        );
    }

    #[test]
    fn an_arm_mount_names_a_known_model_and_a_finite_base() {
        let mounted = MINIMAL.replace(
            "[arm.workspace]",
            "[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\nbase = [-0.7, 0.0, 0.3, 90.0]\n[arm.workspace]",
        );
        let s = Scenario::parse(&mounted, "<test>").expect("valid");
        let mount = s.arms[0].mount.as_ref().expect("mount");
        assert_eq!(mount.model, "gen3-robotiq-2f85");
        assert!((mount.base.translation.vector.x + 0.7).abs() < 1e-12);
        assert_eq!(
            Scenario::parse(MINIMAL, "<test>").expect("valid").arms[0].mount,
            None
        );
        assert_eq!(
            field_of(&mounted.replace("gen3-robotiq-2f85", "ur5")),
            "arm[0].mount.model"
        );
        assert_eq!(
            field_of(&mounted.replace("[-0.7, 0.0, 0.3, 90.0]", "[nan, 0.0, 0.3, 90.0]")),
            "arm[0].mount.base"
        );
        assert_eq!(
            field_of(&mounted.replace("[-0.7, 0.0, 0.3, 90.0]", "[-0.7, 0.0, 0.3]")),
            "arm[0].mount.base"
        );
        // Six values: roll, pitch, yaw. A base on its side, pointing at -x.
        let sideways = Scenario::parse(
            &mounted.replace(
                "[-0.7, 0.0, 0.3, 90.0]",
                "[-0.7, 0.0, 0.3, 0.0, -90.0, 0.0]",
            ),
            "<test>",
        )
        .expect("valid");
        let base = sideways.arms[0].mount.as_ref().expect("mount").base;
        let z = base.rotation * Vector3::z();
        assert!((z - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12, "{z}");
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_the_key() {
        let e = Scenario::parse(
            &MINIMAL.replace("kind = \"beam\"", "kind = \"beam\"\nsise = 3"),
            "<test>",
        )
        .expect_err("unknown key");
        assert!(e.to_string().contains("sise"), "{e}");
        let e = Scenario::parse(&MINIMAL.replace("steps = 10", "steps = \"ten\""), "<test>")
            .expect_err("wrong type");
        assert!(e.to_string().contains("steps"), "{e}");
        let e = Scenario::parse(
            &MINIMAL.replace("kind = \"beam\"", "kind = \"gear\""),
            "<test>",
        )
        .expect_err("unknown kind");
        assert!(
            e.to_string().contains("gear") || e.to_string().contains("kind"),
            "{e}"
        );
    }

    #[test]
    fn missing_file_is_an_io_error() {
        let e = Scenario::load(Path::new("/nonexistent/scenario.toml")).expect_err("missing");
        assert!(matches!(e, ScenarioError::Io { .. }));
    }

    #[test]
    fn an_arm_process_for_an_arm_the_scenario_lacks_is_refused_with_the_known_names() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/square.toml");
        let (scenario, right) = Scenario::load_for_arm(&path, "right").expect("right arm");
        assert_eq!(right, scenario.arms[1]);
        let e = Scenario::load_for_arm(&path, "middle").expect_err("no such arm");
        assert!(matches!(e, ScenarioError::UnknownArm { .. }));
        let text = e.to_string();
        assert!(
            text.contains("`middle`") && text.contains("left, right"),
            "{text}"
        );
    }
}
