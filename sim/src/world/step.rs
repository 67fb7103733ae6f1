//! The simulated world of `sim-world` as a pure, synchronous step over plain
//! data: [`SimWorld::tick`] takes the hand states received since the last
//! tick and the clock (as a value), moves the hands and what they carry,
//! applies the disturbances that are due, takes the cameras' pictures, and
//! returns what to publish and what to report. No bus, no wall clock, no
//! threads: the same inputs give the same outputs, and the tests drive it
//! without a bus. The `sim-world` process ([`super::run`]) only moves bytes
//! between zenoh and this step.

use std::collections::VecDeque;

use bus::{Detections, Frame, HandStateMsg, JointStateMsg, TagDetection, WirePose};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tag_filter::apriltag::{DetectError, TagBitmap};
use tag_filter::camera::{CameraError, Intrinsics};
use tag_filter::render::{Quad, RenderOptions, Renderer, TableScene};
use world_state::{ArmId, CameraSpec, Scenario};

use super::tool_tags::{ToolTagError, ToolTagView, ToolTags};
use super::CameraMode;
use crate::{SimError, Table};

/// A fixed salt so the camera noise stream differs from the initial poses'.
const NOISE_SALT: u64 = 0x5eed_ca3e_0000_0001;

/// How the simulated cell's cameras work, beyond what the scenario says
/// (the `sim-world` command line).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldOptions {
    /// Seed of the camera noise (the initial poses are drawn by the caller).
    pub seed: u64,
    /// What the cameras publish.
    pub camera: CameraMode,
    /// Synthetic frames per second of simulated time, per camera.
    pub frame_hz: f64,
    /// Draw the hands into synthetic frames (they then hide tags).
    pub occlude_hands: bool,
}

/// The clock of one tick, passed in as a value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clock {
    /// Simulated time since the world started, s: what disturbances,
    /// camera latency, synthetic frame rates and head sweeps follow.
    pub sim_s: f64,
    /// Wall-clock stamp the messages taken now carry, µs.
    pub stamp_us: u64,
}

/// Why the simulated world could not be built.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The initial poses are malformed or interpenetrate.
    #[error(transparent)]
    Table(#[from] SimError),
    /// A camera's lens model could not be read.
    #[error("camera {name}: {error}")]
    Camera {
        /// The camera.
        name: String,
        /// What is wrong with its model (in the message, not a source:
        /// printed once).
        error: CameraError,
    },
    /// A tag of the scenario has no tag36h11 bitmap.
    #[error("tag ids of the scenario (tag36h11 has ids 0..587): {0}")]
    TagId(DetectError),
    /// The detection noise cannot be sampled.
    #[error("noise: {0}")]
    Noise(rand_distr::NormalError),
    /// The tags on the grippers cannot be drawn.
    #[error(transparent)]
    ToolTags(#[from] ToolTagError),
    /// The synthetic frame rate is not a positive number.
    #[error("synthetic frame rate {0} Hz: must be positive and finite")]
    FrameRate(f64),
}

/// A camera publishing simulated tag detections.
#[derive(Debug, Clone)]
struct DetectionCamera {
    spec: CameraSpec,
    /// Its lens: a tag is detected only where the camera sees it.
    intrinsics: Intrinsics,
    seq: u64,
}

/// A camera publishing rendered frames.
#[derive(Debug, Clone)]
struct SyntheticCamera {
    spec: CameraSpec,
    renderer: Renderer,
    seq: u64,
    /// Simulated time of its next frame, s.
    next_s: f64,
}

/// A synthetic frame that is due: render it with [`SimWorld::render`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameDue {
    /// Index of the synthetic camera ([`SimWorld::synthetic_cameras`]).
    pub camera: usize,
    /// The frame's sequence number.
    pub seq: u64,
    /// Where the camera looks from at this tick (a head that sweeps is
    /// where it is at this simulated time).
    pub camera_in_table: Isometry3<f64>,
    /// Its head's angles then, rad (`None` for a fixed camera).
    pub pan_tilt: Option<[f64; 2]>,
    /// Seed of the frame's sensor noise.
    pub noise_seed: u64,
}

/// What happened in one tick, for the process's status.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TickStatus {
    /// Errors in the order they happened (the process reports each as its
    /// last error).
    pub errors: Vec<String>,
    /// Hands that closed on a part another hand holds (`contested_grasps`).
    pub contested_grasps: u32,
    /// Disturbances applied (`disturbance`).
    pub disturbances: u32,
    /// Hand states of an arm the scenario does not have, ignored (each is
    /// also an error).
    pub unknown_arm_states: u32,
    /// Hand states whose pose is not finite or not a rotation, ignored.
    pub rejected_hand_poses: u32,
    /// Total goal loss of the table after the tick, `Σ_n g_n` (equation
    /// `eq:goal`).
    pub total_goal_loss: f64,
}

/// What one tick gives the process to publish and report.
#[derive(Debug, Clone, Default)]
pub struct Tick {
    /// Detections whose latency has passed, oldest first, by index of the
    /// detection camera ([`SimWorld::detection_cameras`]).
    pub detections: Vec<(usize, Detections)>,
    /// Synthetic frames due now.
    pub frames: Vec<FrameDue>,
    /// The cell as the due frames see it (`Some` when a frame is due).
    pub scene: Option<Scene>,
    /// Counts, errors and the goal loss.
    pub status: TickStatus,
}

/// What the synthetic cameras see at a tick: the table with its parts,
/// their tags and the surveyed calibration tags (`[[calibration.tag]]`),
/// and the tags on the grippers, each drawn only into the frames of the
/// cameras its face looks at.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// The table, parts, component and calibration tags, hands.
    pub table: TableScene,
    /// The tool tags whose arm's joints are fresh.
    pub tool_tags: Vec<ToolTagView>,
}

impl Scene {
    /// The quads a camera at `camera_in_table` sees: the table's
    /// ([`TableScene::quads`]), then the tool tags facing it.
    #[must_use]
    pub fn quads(&self, camera_in_table: &Isometry3<f64>) -> Vec<Quad> {
        let mut quads = self.table.quads(camera_in_table);
        let to_camera = camera_in_table.inverse();
        for tag in self.tool_tags.iter().filter(|t| t.faces(camera_in_table)) {
            // A hair off the gripper, as the table's tags are off their faces.
            quads.push(Quad::tag(
                to_camera * tag.pose * Isometry3::translation(0.0, 0.0, 1e-4),
                tag.bitmap.clone(),
                tag.size,
            ));
        }
        quads
    }
}

/// The simulated table and its cameras.
#[derive(Debug, Clone)]
pub struct SimWorld {
    scenario: Scenario,
    table: Table,
    cameras: Vec<DetectionCamera>,
    synthetic: Vec<SyntheticCamera>,
    /// Bitmaps of the scenario's tags, in its order.
    bitmaps: Vec<TagBitmap>,
    /// Bitmaps of the scenario's calibration tags, in its order.
    calibration_bitmaps: Vec<TagBitmap>,
    /// The tags on the mounted arms' grippers, at the arms' true bases.
    tool_tags: ToolTags,
    rng: ChaCha8Rng,
    position_noise: Normal<f64>,
    yaw_noise: Normal<f64>,
    /// Delay between capture and publication of detections, s.
    latency_s: f64,
    /// Detections taken and not yet due: (due at, s; camera; message).
    outbox: VecDeque<(f64, usize, Detections)>,
    /// The first disturbance of the scenario not applied yet.
    next_disturbance: usize,
    /// Simulated time of one planner step (disturbances are scheduled in
    /// steps), s.
    step_s: f64,
    frame_period_s: f64,
    seed: u64,
    occlude_hands: bool,
}

impl SimWorld {
    /// The world of `scenario` with its components at `initial`, every
    /// hand at home with the gripper open, and the cameras `options` asks
    /// for (`scenario.perception.cameras`). Reads the cameras' calibration
    /// files, if they name any.
    ///
    /// # Errors
    /// [`WorldError`]: bad initial poses, camera models, tag ids, noise or
    /// frame rate.
    pub fn new(
        scenario: Scenario,
        initial: &[Isometry3<f64>],
        options: &WorldOptions,
    ) -> Result<Self, WorldError> {
        if !(options.frame_hz.is_finite() && options.frame_hz > 0.0) {
            return Err(WorldError::FrameRate(options.frame_hz));
        }
        let table = Table::new(&scenario, initial)?;
        let mut cameras = Vec::new();
        let mut synthetic = Vec::new();
        for spec in &scenario.perception.cameras {
            let intrinsics = Intrinsics::of_camera(spec).map_err(|error| WorldError::Camera {
                name: spec.name.clone(),
                error,
            })?;
            match options.camera {
                CameraMode::Detections => cameras.push(DetectionCamera {
                    spec: spec.clone(),
                    intrinsics,
                    seq: 0,
                }),
                CameraMode::Synthetic => synthetic.push(SyntheticCamera {
                    spec: spec.clone(),
                    renderer: Renderer::new(&intrinsics, scenario.sim.render_supersample),
                    seq: 0,
                    next_s: 0.0,
                }),
            }
        }
        let bitmaps = scenario
            .perception
            .tags
            .iter()
            .map(|t| tag_filter::apriltag::Family::Tag36h11.bitmap(t.id))
            .collect::<Result<Vec<_>, _>>()
            .map_err(WorldError::TagId)?;
        let calibration_bitmaps = scenario
            .calibration
            .iter()
            .map(|t| tag_filter::apriltag::Family::Tag36h11.bitmap(t.id))
            .collect::<Result<Vec<_>, _>>()
            .map_err(WorldError::TagId)?;
        let tool_tags = ToolTags::new(&scenario)?;
        let frame_period_s = 1.0 / options.frame_hz;
        // The cameras take turns through a frame period, not all at once:
        // each frame is rendered and published as soon as it is due,
        // instead of waiting behind the others' renders (six cameras'
        // renders took a quarter of a second in a row, and their frames
        // reached tag-filter together).
        #[allow(clippy::cast_precision_loss)]
        let turn_s = frame_period_s / synthetic.len().max(1) as f64;
        for (k, cam) in synthetic.iter_mut().enumerate() {
            #[allow(clippy::cast_precision_loss)]
            let offset = turn_s * k as f64;
            cam.next_s = offset;
        }
        let noise = scenario.perception.noise;
        let position_noise =
            Normal::new(0.0, noise.position_m.max(0.0)).map_err(WorldError::Noise)?;
        let yaw_noise =
            Normal::new(0.0, noise.yaw_deg.max(0.0).to_radians()).map_err(WorldError::Noise)?;
        // Latency is simulated time: it shrinks with --speed like everything else.
        #[allow(clippy::cast_precision_loss)]
        let latency_s = noise.latency_ms as f64 / 1000.0;
        let step_s = 1.0 / scenario.runtime.tick_hz;
        Ok(Self {
            scenario,
            table,
            cameras,
            synthetic,
            bitmaps,
            calibration_bitmaps,
            tool_tags,
            rng: ChaCha8Rng::seed_from_u64(options.seed ^ NOISE_SALT),
            position_noise,
            yaw_noise,
            latency_s,
            outbox: VecDeque::new(),
            next_disturbance: 0,
            step_s,
            frame_period_s,
            seed: options.seed,
            occlude_hands: options.occlude_hands,
        })
    }

    /// The scenario the world simulates.
    #[must_use]
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The simulated table.
    #[must_use]
    pub fn table(&self) -> &Table {
        &self.table
    }

    /// The cameras publishing detections, in the order [`Tick::detections`]
    /// indexes them.
    pub fn detection_cameras(&self) -> impl Iterator<Item = &CameraSpec> {
        self.cameras.iter().map(|c| &c.spec)
    }

    /// The cameras publishing rendered frames, in the order
    /// [`FrameDue::camera`] indexes them.
    pub fn synthetic_cameras(&self) -> impl Iterator<Item = &CameraSpec> {
        self.synthetic.iter().map(|c| &c.spec)
    }

    /// The names of the arms with a tag on their gripper: sim-world draws
    /// it where their joints ([`Self::on_joints`]) put it.
    pub fn tool_tag_arms(&self) -> impl Iterator<Item = &str> {
        self.tool_tags.arm_names()
    }

    /// Joint states from the bridges of arms with a tool tag, received at
    /// `stamp_us` (wall clock, µs): the next frames draw the tags where
    /// they put them, until they are older than
    /// [`super::tool_tags::JOINTS_STALE_US`]. Returns what was wrong with
    /// those that could not be used (each is ignored).
    pub fn on_joints(
        &mut self,
        stamp_us: u64,
        joints: impl IntoIterator<Item = JointStateMsg>,
    ) -> Vec<String> {
        joints
            .into_iter()
            .filter_map(|msg| self.tool_tags.on_joints(&msg, stamp_us).err())
            .collect()
    }

    /// One tick: hands move to the poses the bridges measured (carrying
    /// and pushing), the disturbances due by `clock.sim_s` are applied, the
    /// detection cameras take their detections (published once their
    /// latency has passed on the same clock) and the synthetic cameras
    /// whose frame is due are listed with the scene they see.
    pub fn tick(
        &mut self,
        clock: Clock,
        hand_states: impl IntoIterator<Item = HandStateMsg>,
    ) -> Tick {
        let mut status = TickStatus::default();
        for state in hand_states {
            self.on_hand_state(&state, &mut status);
        }
        while let Some(d) = self
            .scenario
            .disturbances
            .get(self.next_disturbance)
            .filter(|d| f64::from(d.step) * self.step_s <= clock.sim_s)
        {
            match self.table.disturb(d.component, &d.pose) {
                Ok(()) => status.disturbances += 1,
                Err(e) => status.errors.push(format!("disturbance: {e}")),
            }
            self.next_disturbance += 1;
        }
        self.take_detections(clock);
        let mut detections = Vec::new();
        while self
            .outbox
            .front()
            .is_some_and(|(due, _, _)| *due <= clock.sim_s)
        {
            if let Some((_, c, msg)) = self.outbox.pop_front() {
                detections.push((c, msg));
            }
        }
        let (frames, scene) = self.frames_due(clock);
        status.total_goal_loss = self.table.total_goal_loss();
        Tick {
            detections,
            frames,
            scene,
            status,
        }
    }

    /// A hand state from a bridge: its hand moves there with its gripper
    /// as measured. A pose that is not finite, or an arm the scenario does
    /// not have, is counted and ignored.
    fn on_hand_state(&mut self, state: &HandStateMsg, status: &mut TickStatus) {
        let Ok(pose) = state.pose.to_isometry("hand") else {
            status.rejected_hand_poses += 1;
            return;
        };
        if usize::from(state.arm) >= self.scenario.arms.len() {
            status.unknown_arm_states += 1;
            status
                .errors
                .push(format!("state of unknown arm {}", state.arm));
            return;
        }
        let arm = ArmId(state.arm);
        match self.table.command(arm, &pose, state.gripper_closed) {
            Ok(report) => {
                if let Some(c) = report.contested {
                    // Two hands on one part: the arms broke the rule.
                    status.contested_grasps += 1;
                    status
                        .errors
                        .push(format!("hand {arm} closed on {c}, held by another hand"));
                }
            }
            Err(e) => status.errors.push(format!("hand {arm}: {e}")),
        }
    }

    /// Each detection camera's detections of the table now, with noise and
    /// dropout, into the outbox until their latency has passed.
    fn take_detections(&mut self, clock: Clock) {
        let reporters = reporting_cameras(&self.cameras, &self.scenario, self.table.poses());
        let noise = self.scenario.perception.noise;
        for (c, cam) in self.cameras.iter_mut().enumerate() {
            let camera_inv = cam.spec.pose.inverse();
            let mut tags = Vec::new();
            for (t, tag) in self.scenario.perception.tags.iter().enumerate() {
                let Some(component) = self.table.poses().get(usize::from(tag.component.0)) else {
                    continue;
                };
                let mut in_table = component * tag.offset;
                if !reporters.get(t).is_some_and(|r| r.contains(&c)) {
                    continue;
                }
                if self.rng.random::<f64>() < noise.dropout {
                    continue;
                }
                let jitter = Vector3::new(
                    self.position_noise.sample(&mut self.rng),
                    self.position_noise.sample(&mut self.rng),
                    self.position_noise.sample(&mut self.rng),
                );
                in_table = Isometry3::from_parts(
                    Translation3::from(in_table.translation.vector + jitter),
                    UnitQuaternion::from_axis_angle(
                        &Vector3::z_axis(),
                        self.yaw_noise.sample(&mut self.rng),
                    ) * in_table.rotation,
                );
                let in_camera = camera_inv * in_table;
                tags.push(TagDetection {
                    tag_id: tag.id,
                    pose: WirePose::from_isometry(&in_camera),
                    quality: 1.0,
                    reprojection_px: noise_px(
                        &cam.intrinsics,
                        &(camera_inv * component * tag.offset),
                        &in_camera,
                        tag.size,
                    ),
                    // The simulator reports one pose, the truth with
                    // noise: no second planar solution.
                    ambiguity: 0.0,
                });
            }
            cam.seq += 1;
            self.outbox.push_back((
                clock.sim_s + self.latency_s,
                c,
                Detections {
                    seq: cam.seq,
                    stamp_us: clock.stamp_us,
                    tags,
                },
            ));
        }
    }

    /// The synthetic frames due at `clock` (each camera's next frame then
    /// one frame period later) and the scene they see.
    fn frames_due(&mut self, clock: Clock) -> (Vec<FrameDue>, Option<Scene>) {
        let sim_s = clock.sim_s;
        if !self.synthetic.iter().any(|c| sim_s >= c.next_s) {
            return (Vec::new(), None);
        }
        let table = &self.table;
        let scene = TableScene {
            parts: table
                .poses()
                .iter()
                .zip(table.specs())
                .map(|(p, c)| (*p, c.size))
                .collect(),
            tags: self
                .scenario
                .perception
                .tags
                .iter()
                .zip(&self.bitmaps)
                .filter_map(|(t, b)| {
                    let pose = table.poses().get(usize::from(t.component.0))? * t.offset;
                    Some((b.clone(), t.size, pose))
                })
                .chain(
                    self.scenario
                        .calibration
                        .iter()
                        .zip(&self.calibration_bitmaps)
                        .map(|(t, b)| (b.clone(), t.size, t.pose)),
                )
                .collect(),
            hands: if self.occlude_hands {
                table
                    .hands()
                    .iter()
                    .map(|h| {
                        let p = h.pose.translation.vector;
                        let yaw = world_state::yaw_of(&h.pose);
                        (world_state::table_pose(p.x, p.y, p.z + 0.08, yaw), 0.04)
                    })
                    .collect()
            } else {
                Vec::new()
            },
        };
        let mut due = Vec::new();
        for (k, cam) in self.synthetic.iter_mut().enumerate() {
            if sim_s < cam.next_s {
                continue;
            }
            while cam.next_s <= sim_s {
                cam.next_s += self.frame_period_s;
            }
            let noise_seed = self.seed ^ NOISE_SALT ^ cam.seq;
            // A head that sweeps is where it is at this frame's simulated
            // time, and the frame says so.
            let (camera_in_table, pan_tilt) = cam.spec.at(sim_s);
            cam.seq += 1;
            due.push(FrameDue {
                camera: k,
                seq: cam.seq,
                camera_in_table,
                pan_tilt,
                noise_seed,
            });
        }
        let scene = Scene {
            table: scene,
            tool_tags: self.tool_tags.views(clock.stamp_us),
        };
        (due, Some(scene))
    }

    /// Render a due frame of `scene`, stamped `stamp_us`; `None` for a
    /// camera this world does not have.
    #[must_use]
    pub fn render(&self, scene: &Scene, due: &FrameDue, stamp_us: u64) -> Option<Frame> {
        let cam = self.synthetic.get(due.camera)?;
        let options = RenderOptions {
            seed: due.noise_seed,
            ..RenderOptions::default()
        };
        let image = cam
            .renderer
            .render(&scene.quads(&due.camera_in_table), &options);
        Some(Frame {
            seq: due.seq,
            stamp_us,
            width: cam.spec.width,
            height: cam.spec.height,
            pan_tilt: due.pan_tilt,
            pixels: image.pixels,
        })
    }
}

/// The reprojection error a simulated detection carries: the RMS distance,
/// pixels, between the tag's corners where it is (`truth`, camera frame)
/// and where its noisy reported pose puts them, the error a camera would
/// measure of that pose against the corners it saw. 0 (not known) where a
/// corner does not project (a tag reported by the nearest camera though
/// none sees it).
fn noise_px(
    intrinsics: &Intrinsics,
    truth: &Isometry3<f64>,
    reported: &Isometry3<f64>,
    size: f64,
) -> f64 {
    let corners = tag_filter::pose::tag_corners(size);
    let seen: Option<Vec<nalgebra::Vector2<f64>>> = corners
        .iter()
        .map(|c| intrinsics.project(&(truth * c)))
        .collect();
    seen.map_or(0.0, |pixels| {
        let px = tag_filter::bundle::reprojection_px(intrinsics, reported, &corners, &pixels);
        if px.is_finite() {
            px
        } else {
            0.0
        }
    })
}

/// For each tag of the scenario, the cameras that report it: those that see
/// its whole print (`tag_filter::camera::sees_tag`), so a cell of several
/// cameras reports a tag once, or twice where views overlap; a tag none
/// sees, by the camera nearest it. Simulated detections stand for
/// perception that works, as they did with one camera reporting every tag:
/// a part carried high near the edge of a 1.5 m rig, or held by an arm
/// killed mid-carry, leaves every view, and the survivors would hold
/// forever (the kill test, seed 5). `--camera synthetic` has the blind
/// spots a real rig has.
fn reporting_cameras(
    cameras: &[DetectionCamera],
    scenario: &Scenario,
    poses: &[Isometry3<f64>],
) -> Vec<Vec<usize>> {
    scenario
        .perception
        .tags
        .iter()
        .map(|tag| {
            let Some(component) = poses.get(usize::from(tag.component.0)) else {
                return Vec::new();
            };
            let in_table = component * tag.offset;
            let seen: Vec<usize> = cameras
                .iter()
                .enumerate()
                .filter(|(_, cam)| {
                    tag_filter::camera::sees_tag(
                        &cam.intrinsics,
                        &cam.spec.pose,
                        &in_table,
                        tag.size,
                    )
                })
                .map(|(c, _)| c)
                .collect();
            if !seen.is_empty() {
                return seen;
            }
            let distance = |cam: &DetectionCamera| {
                (cam.spec.pose.translation.vector - in_table.translation.vector).norm()
            };
            cameras
                .iter()
                .enumerate()
                .min_by(|(_, a), (_, b)| distance(a).total_cmp(&distance(b)))
                .map(|(c, _)| vec![c])
                .unwrap_or_default()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_state::table_pose;

    /// Two beams far apart, two arms, one camera straight above, no noise,
    /// 40 ms of latency, a disturbance at step 5 (0.5 s at 10 Hz).
    const CELL: &str = r#"
[scenario]
name = "cell"
steps = 100

[[component]]
name = "b0"
kind = "beam"
size = [0.3, 0.04, 0.04]
goal = [-0.3, 0.0, 0.02, 0.0]

[[component]]
name = "b1"
kind = "beam"
size = [0.3, 0.04, 0.04]
goal = [0.3, 0.0, 0.02, 0.0]

[[arm]]
name = "left"
home = [-0.5, 0.3, 0.3, 0.0]
[arm.workspace]
min = [-1.0, -1.0, 0.0]
max = [1.0, 1.0, 0.6]

[[arm]]
name = "right"
home = [0.5, 0.3, 0.3, 0.0]
[arm.workspace]
min = [-1.0, -1.0, 0.0]
max = [1.0, 1.0, 0.6]

[[disturbance]]
step = 5
component = "b1"
pose = [0.3, -0.4, 0.02, 0.0]

[[perception.camera]]
name = "top"
pose = [0.0, 0.0, 1.5, 180, 0, 0]
width = 64
height = 48

[perception.noise]
position_m = 0.0
yaw_deg = 0.0
dropout = 0.0
latency_ms = 40
"#;

    fn scenario(text: &str) -> Scenario {
        Scenario::parse(text, "<test>").expect("valid scenario")
    }

    fn options(camera: CameraMode) -> WorldOptions {
        WorldOptions {
            seed: 3,
            camera,
            frame_hz: 5.0,
            occlude_hands: false,
        }
    }

    /// The world of `text` with its parts at their goals.
    fn world(text: &str, camera: CameraMode) -> SimWorld {
        let s = scenario(text);
        let at_goals: Vec<_> = s.components.iter().map(|c| c.goal).collect();
        SimWorld::new(s, &at_goals, &options(camera)).expect("world")
    }

    fn at(sim_s: f64) -> Clock {
        Clock {
            sim_s,
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            stamp_us: 1_000_000 + (sim_s * 1e6) as u64,
        }
    }

    fn hand(arm: u16, pose: &Isometry3<f64>, closed: bool) -> HandStateMsg {
        HandStateMsg {
            arm,
            seq: 1,
            stamp_us: 1,
            pose: WirePose::from_isometry(pose),
            gripper_closed: closed,
            halted: false,
        }
    }

    /// Where the camera says tag `id` is, in the table frame.
    fn seen_at(w: &SimWorld, d: &Detections, id: u32) -> Option<Vector3<f64>> {
        let camera = w.detection_cameras().next()?.pose;
        let tag = d.tags.iter().find(|t| t.tag_id == id)?;
        let in_camera = tag.pose.to_isometry("tag").ok()?;
        Some((camera * in_camera).translation.vector)
    }

    #[test]
    fn a_simulated_detection_fits_its_corners_as_far_as_its_noise_moved_it() {
        let k = Intrinsics::ideal(640, 480, 60.0);
        let truth = Isometry3::from_parts(
            Translation3::new(0.05, 0.0, 1.0),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.2),
        );
        assert!(noise_px(&k, &truth, &truth, 0.04) < 1e-9, "no noise");
        // 1 mm sideways at 1 m: every corner f · 1 mm away.
        let moved = Isometry3::translation(0.001, 0.0, 0.0) * truth;
        let px = noise_px(&k, &truth, &moved, 0.04);
        assert!((px - k.fx * 0.001).abs() < 0.01 * k.fx * 0.001, "{px} px");
        // Behind the camera: not known.
        let behind = Isometry3::translation(0.0, 0.0, -2.0) * truth;
        assert_eq!(noise_px(&k, &behind, &truth, 0.04), 0.0);
    }

    #[test]
    fn a_closed_hand_at_a_component_carries_it_and_the_camera_sees_it_move() {
        let mut w = world(CELL, CameraMode::Detections);
        let b0 = w.scenario().components[0].goal;
        // The gripper closes where the hand is: moved there open first.
        w.tick(at(0.0), [hand(0, &b0, false)]);
        assert_eq!(w.table().held_by()[0], None);
        let first = w.tick(at(0.05), [hand(0, &b0, true)]);
        assert_eq!(first.status.errors, Vec::<String>::new());
        assert_eq!(w.table().held_by()[0], Some(ArmId(0)));
        // Carried 0.2 m along y and lifted 0.1 m.
        let lifted = table_pose(-0.3, 0.2, 0.12, 0.0);
        let moved = w.tick(at(0.1), [hand(0, &lifted, true)]);
        let part = w.table().poses()[0].translation.vector;
        assert!(
            (part - Vector3::new(-0.3, 0.2, 0.12)).norm() < 1e-9,
            "{part}"
        );
        // The other beam did not move, and the goal loss is the carry's.
        assert_eq!(w.table().poses()[1], w.scenario().components[1].goal);
        assert!((moved.status.total_goal_loss - (0.04 + 0.01)).abs() < 1e-9);
        // Detections taken at 0.1 s come out 40 ms later, showing the carry:
        // b0's tags (ids 0 and 1) at ±¼ of its length on its top face.
        let later = w.tick(at(0.15), []);
        let (_, d) = later
            .detections
            .iter()
            .find(|(_, d)| d.stamp_us == at(0.1).stamp_us)
            .expect("the detections taken at 0.1 s");
        let tag0 = seen_at(&w, d, 0).expect("tag 0 seen");
        assert!(
            (tag0 - Vector3::new(-0.375, 0.2, 0.14)).norm() < 1e-9,
            "{tag0}"
        );
        // Opened: let go of where it is.
        w.tick(at(0.2), [hand(0, &lifted, false)]);
        assert_eq!(w.table().held_by()[0], None);
        w.tick(at(0.3), [hand(0, &table_pose(-0.3, 0.5, 0.3, 0.0), false)]);
        let part = w.table().poses()[0].translation.vector;
        assert!(
            (part - Vector3::new(-0.3, 0.2, 0.12)).norm() < 1e-9,
            "{part}"
        );
    }

    #[test]
    fn a_hand_state_for_an_unknown_arm_is_counted_and_ignored() {
        let mut w = world(CELL, CameraMode::Detections);
        let before = w.table().clone();
        let b0 = w.scenario().components[0].goal;
        let tick = w.tick(at(0.0), [hand(7, &b0, true)]);
        assert_eq!(tick.status.unknown_arm_states, 1);
        assert_eq!(tick.status.errors, ["state of unknown arm 7"]);
        assert_eq!(w.table().poses(), before.poses());
        assert_eq!(w.table().hands(), before.hands());
        assert_eq!(w.table().held_by(), before.held_by());
        // A known arm in the same batch still moves.
        let tick = w.tick(
            at(0.1),
            [hand(1, &b0, false), hand(9, &b0, true), hand(1, &b0, true)],
        );
        assert_eq!(tick.status.unknown_arm_states, 1);
        assert_eq!(w.table().held_by()[0], Some(ArmId(1)));
    }

    #[test]
    fn hand_states_with_nan_or_non_rotation_poses_are_rejected() {
        let mut w = world(CELL, CameraMode::Detections);
        let before = w.table().clone();
        let b0 = w.scenario().components[0].goal;
        let mut nan = hand(0, &b0, true);
        nan.pose.x = f64::NAN;
        let mut infinite = hand(1, &b0, true);
        infinite.pose.qw = f64::INFINITY;
        let mut squashed = hand(0, &b0, true);
        squashed.pose.qw = 0.5;
        let tick = w.tick(at(0.0), [nan, infinite, squashed]);
        assert_eq!(tick.status.rejected_hand_poses, 3);
        assert_eq!(tick.status.unknown_arm_states, 0);
        assert!(tick.status.errors.is_empty(), "{:?}", tick.status.errors);
        assert_eq!(w.table().hands(), before.hands());
        assert_eq!(w.table().held_by(), before.held_by());
        assert!(tick.status.total_goal_loss.is_finite());
    }

    #[test]
    fn two_hands_closing_on_one_part_are_counted_as_contested() {
        let mut w = world(CELL, CameraMode::Detections);
        let b0 = w.scenario().components[0].goal;
        w.tick(at(0.0), [hand(0, &b0, false), hand(1, &b0, false)]);
        let tick = w.tick(at(0.1), [hand(0, &b0, true), hand(1, &b0, true)]);
        assert_eq!(tick.status.contested_grasps, 1);
        assert_eq!(
            tick.status.errors,
            ["hand arm1 closed on c0, held by another hand"]
        );
    }

    #[test]
    fn published_poses_advance_with_the_clock_passed_in() {
        let mut w = world(CELL, CameraMode::Detections);
        // Tag 2 is b1's first tag: at x = 0.3 − 0.075 on its top face.
        let before = Vector3::new(0.225, 0.0, 0.04);
        let after = Vector3::new(0.225, -0.4, 0.04);
        // Nothing is out before its latency has passed on the clock given,
        // however fast the ticks come.
        let t0 = w.tick(at(0.0), []);
        assert!(t0.detections.is_empty());
        let t1 = w.tick(at(0.039), []);
        assert!(t1.detections.is_empty());
        let t2 = w.tick(at(0.04), []);
        assert_eq!(t2.detections.len(), 1);
        let (c, d) = &t2.detections[0];
        assert_eq!((*c, d.seq, d.stamp_us), (0, 1, at(0.0).stamp_us));
        let seen = seen_at(&w, d, 2).expect("tag 2");
        assert!((seen - before).norm() < 1e-9, "{seen}");
        // The disturbance at step 5 waits for 0.5 s of simulated time ...
        let early = w.tick(at(0.49), []);
        assert_eq!(early.status.disturbances, 0);
        assert_eq!(w.table().poses()[1], w.scenario().components[1].goal);
        // ... happens then, once ...
        let due = w.tick(at(0.5), []);
        assert_eq!(due.status.disturbances, 1);
        // ... and the detections taken since show it, 40 ms later.
        let shown = w.tick(at(0.6), []);
        assert_eq!(shown.status.disturbances, 0);
        let (_, d) = shown
            .detections
            .iter()
            .find(|(_, d)| d.stamp_us == at(0.5).stamp_us)
            .expect("the detections taken at 0.5 s");
        let seen = seen_at(&w, d, 2).expect("tag 2");
        assert!((seen - after).norm() < 1e-9, "{seen}");
        // Every detection taken comes out once, in order (the one taken
        // at 0.6 s is not due yet).
        let seqs: Vec<u64> = [t2, early, due, shown]
            .iter()
            .flat_map(|t| t.detections.iter().map(|(_, d)| d.seq))
            .collect();
        assert_eq!(seqs, (1..=5).collect::<Vec<_>>());
    }

    #[test]
    fn synthetic_cameras_take_turns_on_the_clock_passed_in() {
        let two = CELL.replace(
            "[perception.noise]",
            "[[perception.camera]]\nname = \"side\"\npose = [0.5, 0.0, 1.5, 180, 0, 0]\nwidth = 64\nheight = 48\n\n[perception.noise]",
        );
        let mut w = world(&two, CameraMode::Synthetic);
        assert_eq!(w.detection_cameras().count(), 0);
        assert_eq!(w.synthetic_cameras().count(), 2);
        // 5 Hz, two cameras: `top` at 0, 0.2, 0.4 s; `side` at 0.1, 0.3 s.
        let due = |w: &mut SimWorld, t: f64| {
            w.tick(at(t), [])
                .frames
                .iter()
                .map(|f| (f.camera, f.seq))
                .collect::<Vec<_>>()
        };
        assert_eq!(due(&mut w, 0.0), [(0, 1)]);
        assert_eq!(due(&mut w, 0.05), []);
        assert_eq!(due(&mut w, 0.1), [(1, 1)]);
        assert_eq!(due(&mut w, 0.2), [(0, 2)]);
        // A late tick takes each camera's frame once and skips the rest.
        assert_eq!(due(&mut w, 0.75), [(0, 3), (1, 2)]);
        assert_eq!(due(&mut w, 0.79), []);
        assert_eq!(due(&mut w, 0.8), [(0, 4)]);
        // A frame is rendered from the table as it was at its tick.
        let tick = w.tick(at(0.9), []);
        let scene = tick.scene.as_ref().expect("a frame is due");
        let frame = w.render(scene, &tick.frames[0], 42).expect("a camera");
        assert_eq!((frame.seq, frame.stamp_us), (3, 42));
        assert_eq!((frame.width, frame.height, frame.pan_tilt), (64, 48, None));
        assert_eq!(frame.pixels.len(), 64 * 48);
        assert!(frame.pixels.iter().any(|p| *p != frame.pixels[0]));
        let missing = FrameDue {
            camera: 5,
            ..tick.frames[0]
        };
        assert!(w.render(scene, &missing, 42).is_none());
    }

    /// A run of ticks of the world of `text` (noise on) with a carry and a
    /// disturbance: all it published and reported.
    fn run(text: &str, seed: u64) -> (Vec<(usize, Detections)>, Vec<TickStatus>) {
        let s = scenario(text);
        let goals: Vec<_> = s.components.iter().map(|c| c.goal).collect();
        let mut w = SimWorld::new(
            s,
            &goals,
            &WorldOptions {
                seed,
                ..options(CameraMode::Detections)
            },
        )
        .expect("world");
        let b0 = w.scenario().components[0].goal;
        let mut published = Vec::new();
        let mut statuses = Vec::new();
        for k in 0..12u32 {
            let t = f64::from(k) * 0.05;
            let y = 0.02 * f64::from(k);
            // Arrives open, closes at the next tick, carries, lets go.
            let states = [hand(
                0,
                &(Translation3::new(0.0, y, 0.0) * b0),
                (1..8).contains(&k),
            )];
            let tick = w.tick(at(t), states);
            published.extend(tick.detections);
            statuses.push(tick.status);
        }
        (published, statuses)
    }

    #[test]
    fn the_same_inputs_give_the_same_outputs() {
        let noisy = CELL
            .replace("position_m = 0.0", "position_m = 0.002")
            .replace(
                "yaw_deg = 0.0\ndropout = 0.0",
                "yaw_deg = 1.0\ndropout = 0.2",
            );
        let a = run(&noisy, 11);
        let b = run(&noisy, 11);
        assert!(!a.0.is_empty());
        assert_eq!(a, b);
        assert!(a.1.iter().any(|s| s.disturbances == 1));
        assert!(
            a.1.iter().any(|s| s.total_goal_loss > 0.01),
            "b0 was carried"
        );
        // The noise is the seed's: another seed sees differently.
        let c = run(&noisy, 12);
        assert_ne!(a.0, c.0);
        assert_eq!(a.1, c.1, "the table does not depend on the camera noise");
    }

    #[test]
    fn a_bad_frame_rate_or_tag_id_is_refused_at_construction() {
        let s = scenario(CELL);
        let goals: Vec<_> = s.components.iter().map(|c| c.goal).collect();
        for hz in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let bad = WorldOptions {
                frame_hz: hz,
                ..options(CameraMode::Synthetic)
            };
            assert!(matches!(
                SimWorld::new(s.clone(), &goals, &bad),
                Err(WorldError::FrameRate(_))
            ));
        }
        let far = format!(
            "{CELL}\n[[perception.tag]]\nid = 900\ncomponent = \"b0\"\noffset = [0.0, 0.0, 0.02, 0.0]\n"
        );
        let e = SimWorld::new(scenario(&far), &goals, &options(CameraMode::Detections))
            .expect_err("no tag 900 in tag36h11");
        assert!(e.to_string().contains("tag36h11"), "{e}");
        let e = SimWorld::new(s, &goals[..1], &options(CameraMode::Detections))
            .expect_err("one pose for two parts");
        assert!(matches!(e, WorldError::Table(SimError::PoseCount { .. })));
    }
}
