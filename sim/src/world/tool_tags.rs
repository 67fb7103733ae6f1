//! The tags on the grippers of mounted arms (`[arm.mount] tool_tag`), for
//! the synthetic cameras: each arm's latest joints, as its bridge
//! publishes them (`<prefix>/arm/<arm>/joints`), put the tag at
//! `base · fk(q) · offset` in the table frame, with the arm model's forward
//! kinematics (`kinova_bridge::gen3::ArmModel::fk`) and the base the
//! scenario sim-world was started with (the truth a calibration recovers).
//! A tag is drawn only while its joints are fresh and its face looks at
//! the camera. Pure: messages and the clock in, poses out.

use bus::JointStateMsg;
use kinova_bridge::gen3::{ArmModel, Joints, ModelError, DOF};
use nalgebra::{Isometry3, Vector3};
use tag_filter::apriltag::{DetectError, Family, TagBitmap};
use world_state::{ArmId, Scenario, ToolTagSpec};

/// Joints received longer ago than this, µs (wall clock), hide the tag: an
/// arm whose bridge stopped publishing is no longer known to be there.
pub const JOINTS_STALE_US: u64 = 500_000;

/// Why the tool tags of a scenario cannot be drawn.
#[derive(Debug, thiserror::Error)]
pub enum ToolTagError {
    /// The arm model named by a mount has no kinematics here.
    #[error("arm `{arm}`: no kinematics for arm model `{model}`")]
    UnknownModel {
        /// The arm.
        arm: String,
        /// Its mount's model.
        model: String,
    },
    /// The built-in model did not load.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A tool tag's id has no tag36h11 bitmap.
    #[error("tool tag of arm `{arm}`: {error}")]
    TagId {
        /// The arm.
        arm: String,
        /// The bitmap's error.
        error: DetectError,
    },
}

/// One arm's tool tag and what is known of where it is.
#[derive(Debug, Clone)]
struct ArmTag {
    arm: ArmId,
    name: String,
    base: Isometry3<f64>,
    spec: ToolTagSpec,
    bitmap: TagBitmap,
    /// The latest joints and when they were received, µs.
    joints: Option<(Joints, u64)>,
}

/// A tool tag where a camera may draw it.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolTagView {
    /// The arm carrying it.
    pub arm: ArmId,
    /// Its bitmap.
    pub bitmap: TagBitmap,
    /// Edge of its black square, m.
    pub size: f64,
    /// The tag frame in the table frame.
    pub pose: Isometry3<f64>,
}

impl ToolTagView {
    /// Whether the tag's printed face looks at a camera at
    /// `camera_in_table` (the camera is on the side its z axis points to).
    #[must_use]
    pub fn faces(&self, camera_in_table: &Isometry3<f64>) -> bool {
        let normal = self.pose.rotation * Vector3::z();
        let to_camera = camera_in_table.translation.vector - self.pose.translation.vector;
        normal.dot(&to_camera) > 0.0
    }
}

/// The tool tag at joints `q`: `base · fk(q) · offset`.
#[must_use]
pub fn tool_tag_pose(
    model: &ArmModel,
    base: &Isometry3<f64>,
    q: &Joints,
    offset: &Isometry3<f64>,
) -> Isometry3<f64> {
    base * model.fk(q) * offset
}

/// The tool tags of a scenario's arms.
#[derive(Debug, Clone)]
pub struct ToolTags {
    model: ArmModel,
    tags: Vec<ArmTag>,
}

impl ToolTags {
    /// The tool tags of `scenario`'s mounted arms, at their true bases;
    /// none known to be anywhere until joints come.
    ///
    /// # Errors
    /// [`ToolTagError`]: a model without kinematics, a tag id without a
    /// bitmap.
    pub fn new(scenario: &Scenario) -> Result<Self, ToolTagError> {
        let model = ArmModel::gen3()?;
        let mut tags = Vec::new();
        for arm in &scenario.arms {
            let Some(mount) = &arm.mount else { continue };
            let Some(spec) = &mount.tool_tag else {
                continue;
            };
            if mount.model != "gen3-robotiq-2f85" {
                return Err(ToolTagError::UnknownModel {
                    arm: arm.name.clone(),
                    model: mount.model.clone(),
                });
            }
            let bitmap = Family::Tag36h11
                .bitmap(spec.id)
                .map_err(|error| ToolTagError::TagId {
                    arm: arm.name.clone(),
                    error,
                })?;
            tags.push(ArmTag {
                arm: arm.id,
                name: arm.name.clone(),
                base: mount.base,
                spec: spec.clone(),
                bitmap,
                joints: None,
            });
        }
        Ok(Self { model, tags })
    }

    /// Whether no arm carries a tool tag.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.tags.is_empty()
    }

    /// The names of the arms carrying a tool tag (whose joints to
    /// subscribe to).
    pub fn arm_names(&self) -> impl Iterator<Item = &str> {
        self.tags.iter().map(|t| t.name.as_str())
    }

    /// An arm's joints, received at `now_us` (wall clock, µs). Joints of an
    /// arm without a tool tag are ignored.
    ///
    /// # Errors
    /// A message with other than the model's seven joints (the message
    /// names the arm); the last good joints are kept.
    pub fn on_joints(&mut self, msg: &JointStateMsg, now_us: u64) -> Result<(), String> {
        let Some(tag) = self.tags.iter_mut().find(|t| t.arm.0 == msg.arm) else {
            return Ok(());
        };
        if msg.position.len() != DOF || !msg.position.iter().all(|v| v.is_finite()) {
            return Err(format!(
                "joints of arm `{}`: {} positions, expected {DOF} finite ones",
                tag.name,
                msg.position.len()
            ));
        }
        tag.joints = Some((Joints::from_column_slice(&msg.position), now_us));
        Ok(())
    }

    /// The tool tags whose joints are fresh at `now_us`, where those joints
    /// put them.
    #[must_use]
    pub fn views(&self, now_us: u64) -> Vec<ToolTagView> {
        self.tags
            .iter()
            .filter_map(|t| {
                let (q, at) = t.joints?;
                if now_us.saturating_sub(at) > JOINTS_STALE_US {
                    return None;
                }
                Some(ToolTagView {
                    arm: t.arm,
                    bitmap: t.bitmap.clone(),
                    size: t.spec.size,
                    pose: tool_tag_pose(&self.model, &t.base, &q, &t.spec.offset),
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinova_bridge::gen3::HOME;
    use tag_filter::camera::{sees_tag, Intrinsics};

    /// The fixture of the calibration tests: two cameras, eight surveyed
    /// tags, two Gen3 arms with a tag on each gripper.
    fn truth() -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/calibration-truth.toml");
        Scenario::load(&path).expect("calibration-truth.toml")
    }

    /// An arm's joints as its bridge publishes them.
    fn joints(arm: u16, q: &Joints) -> JointStateMsg {
        JointStateMsg {
            arm,
            seq: 1,
            stamp_us: 1,
            position: q.iter().copied().collect(),
            velocity: vec![0.0; DOF],
        }
    }

    /// The joints the bridge starts an arm at: its hand at `home`.
    fn home_joints(s: &Scenario, arm: usize) -> Joints {
        let spec = &s.arms[arm];
        let mount = spec.mount.as_ref().expect("a mounted arm");
        kinova_bridge::service::gen3_for(spec, mount)
            .expect("the bridge starts the arm")
            .joints()
            .q
    }

    #[test]
    fn the_fixtures_table_tags_are_in_every_cameras_view_and_its_arms_start() {
        let s = truth();
        assert_eq!(s.perception.cameras.len(), 2);
        assert_eq!(s.calibration.len(), 8);
        for cam in &s.perception.cameras {
            let intrinsics = Intrinsics::of_camera(cam).expect("camera");
            for t in &s.calibration {
                assert!(
                    sees_tag(&intrinsics, &cam.pose, &t.pose, t.size),
                    "{} does not see tag {}",
                    cam.name,
                    t.id
                );
            }
        }
        // Both bridges start: every point of each set reachable with the
        // gripper down, and the homes; every goal in some arm's set.
        let model = ArmModel::gen3().expect("model");
        for arm in &s.arms {
            let mount = arm.mount.as_ref().expect("mounted");
            assert!(mount.tool_tag.is_some(), "{}", arm.name);
            let missed =
                kinova_bridge::gen3_arm::unreachable_points(&model, &mount.base, &arm.reachable, 3);
            assert!(missed.is_empty(), "{}: {missed:?}", arm.name);
            // And with the base 4 cm off outward, sideways, up or down (a
            // calibration test's perturbed copy must start too).
            let outward = mount.base.translation.vector.x.signum();
            for d in [
                Vector3::new(0.04 * outward, 0.0, 0.0),
                Vector3::new(0.0, 0.04, 0.0),
                Vector3::new(0.0, -0.04, 0.0),
                Vector3::new(0.0, 0.0, 0.04),
                Vector3::new(0.0, 0.0, -0.04),
            ] {
                let base = Isometry3::from_parts(d.into(), nalgebra::UnitQuaternion::identity())
                    * mount.base;
                let missed =
                    kinova_bridge::gen3_arm::unreachable_points(&model, &base, &arm.reachable, 3);
                assert!(missed.is_empty(), "{} moved {d}: {missed:?}", arm.name);
            }
        }
        for c in &s.components {
            let p = c.goal.translation.vector;
            assert!(
                s.arms.iter().any(|a| a.workspace.contains(&p, 0.0)),
                "{}",
                c.name
            );
        }
        // At home each tool tag faces both cameras and is in their view.
        let mut tags = ToolTags::new(&s).expect("tool tags");
        for arm in 0..2 {
            let q = home_joints(&s, arm);
            let msg = joints(s.arms[arm].id.0, &q);
            tags.on_joints(&msg, 10).expect("seven joints");
        }
        let views = tags.views(10);
        assert_eq!(views.len(), 2);
        for (view, cam) in views
            .iter()
            .flat_map(|v| s.perception.cameras.iter().map(move |c| (v, c)))
        {
            let intrinsics = Intrinsics::of_camera(cam).expect("camera");
            assert!(view.faces(&cam.pose), "{} at {}", cam.name, view.arm);
            assert!(
                sees_tag(&intrinsics, &cam.pose, &view.pose, view.size),
                "{} at {}",
                cam.name,
                view.arm
            );
        }
    }

    #[test]
    fn joints_put_the_tool_tag_at_the_forward_kinematics_pose_while_fresh() {
        let s = truth();
        let model = ArmModel::gen3().expect("model");
        let mut tags = ToolTags::new(&s).expect("tool tags");
        assert!(!tags.is_empty());
        assert_eq!(tags.arm_names().collect::<Vec<_>>(), ["left", "right"]);
        // Nothing drawn before joints come.
        assert!(tags.views(0).is_empty());
        let q = Joints::from(HOME);
        let t0 = 5_000_000;
        tags.on_joints(&joints(0, &q), t0).expect("seven joints");
        let views = tags.views(t0);
        assert_eq!(views.len(), 1, "only the left arm's joints came");
        let view = &views[0];
        assert_eq!((view.arm, view.size), (ArmId(0), 0.04));
        // base · flange · 0.12 m along its z (the 2F-85's tool_frame) · offset.
        let mount = s.arms[0].mount.as_ref().expect("mount");
        let offset = mount.tool_tag.as_ref().expect("tool tag").offset;
        let expected =
            mount.base * model.frames(&q)[DOF] * Isometry3::translation(0.0, 0.0, 0.12) * offset;
        assert!((view.pose.translation.vector - expected.translation.vector).norm() < 1e-9);
        assert!(view.pose.rotation.angle_to(&expected.rotation) < 1e-9);
        // Drawn into the frames of a camera its face looks at, as a tag
        // quad at its pose, not into those of a camera behind it.
        let scene = super::super::Scene {
            table: tag_filter::render::TableScene::default(),
            tool_tags: views.clone(),
        };
        let normal = view.pose.rotation * Vector3::z();
        let camera_at = |side: f64| {
            let eye = view.pose.translation.vector + normal * side;
            Isometry3::face_towards(
                &eye.into(),
                &view.pose.translation.vector.into(),
                &Vector3::x(),
            )
        };
        let front = camera_at(1.0);
        let quads = scene.quads(&front);
        let table_quads = scene.table.quads(&front).len();
        assert_eq!(quads.len(), table_quads + 1);
        let quad = quads.last().expect("the tag");
        let at = front * quad.pose;
        assert!((at.translation.vector - view.pose.translation.vector).norm() < 2e-4);
        assert!(
            matches!(&quad.texture, tag_filter::render::Texture::Tag { size, .. } if *size == 0.04)
        );
        assert_eq!(scene.quads(&camera_at(-1.0)).len(), table_quads);
        // Stale joints hide it; fresh ones show it again where they say.
        assert_eq!(tags.views(t0 + JOINTS_STALE_US).len(), 1);
        assert!(tags.views(t0 + JOINTS_STALE_US + 1).is_empty());
        let mut moved = q;
        moved[0] += 0.3;
        tags.on_joints(&joints(0, &moved), t0 + 2 * JOINTS_STALE_US)
            .expect("seven joints");
        let again = tags.views(t0 + 2 * JOINTS_STALE_US);
        assert!((again[0].pose.translation.vector - view.pose.translation.vector).norm() > 0.05);
        // Joints of the wrong count are refused and the last good kept;
        // joints of an arm without a tool tag are ignored.
        let mut short = joints(0, &q);
        short.position.pop();
        let e = tags
            .on_joints(&short, t0 + 2 * JOINTS_STALE_US)
            .expect_err("six joints");
        assert!(e.contains("`left`"), "{e}");
        assert_eq!(tags.views(t0 + 2 * JOINTS_STALE_US), again);
        assert!(tags.on_joints(&joints(7, &q), t0).is_ok());
    }

    #[test]
    fn the_tags_are_rendered_where_they_project_and_detected_there() {
        use super::super::{CameraMode, Clock, SimWorld, WorldOptions};
        use tag_filter::apriltag::{Detector, DetectorConfig};
        let s = truth();
        let goals: Vec<_> = s.components.iter().map(|c| c.goal).collect();
        let left = home_joints(&s, 0);
        let options = WorldOptions {
            seed: 1,
            camera: CameraMode::Synthetic,
            frame_hz: 5.0,
            occlude_hands: false,
        };
        let mut world = SimWorld::new(s.clone(), &goals, &options).expect("world");
        assert_eq!(world.tool_tag_arms().collect::<Vec<_>>(), ["left", "right"]);
        let mut detector = Detector::new(
            &[Family::Tag36h11],
            DetectorConfig {
                quad_decimate: 1.0,
                ..DetectorConfig::default()
            },
        )
        .expect("detector");
        assert!(world.on_joints(1_000_000, [joints(0, &left)]).is_empty());
        // `top`'s frame at 0 s, `side`'s at 0.1 s (they take turns).
        for (k, sim_s) in [0.0, 0.1].into_iter().enumerate() {
            let clock = Clock {
                sim_s,
                stamp_us: 1_000_000 + 100_000 * k as u64,
            };
            let tick = world.tick(clock, []);
            let scene = tick.scene.as_ref().expect("a frame is due");
            assert_eq!(
                scene.tool_tags.len(),
                1,
                "the right arm's joints never came"
            );
            let due = tick.frames.first().expect("a camera's frame");
            assert_eq!(due.camera, k);
            let frame = world.render(scene, due, clock.stamp_us).expect("rendered");
            let cam = &s.perception.cameras[due.camera];
            let intrinsics = Intrinsics::of_camera(cam).expect("camera");
            let grey = tag_filter::images::Grey {
                width: frame.width as usize,
                height: frame.height as usize,
                pixels: frame.pixels,
            };
            let found = detector.detect(grey.view()).expect("detections");
            let expected = s
                .calibration
                .iter()
                .map(|t| (t.id, t.pose))
                .chain(scene.tool_tags.iter().map(|t| (200, t.pose)));
            for (id, pose) in expected {
                let at = intrinsics
                    .project(&(due.camera_in_table.inverse() * pose * nalgebra::Point3::origin()))
                    .expect("in front of the camera");
                let d = found
                    .iter()
                    .find(|d| d.id == id)
                    .unwrap_or_else(|| panic!("{}: tag {id} not detected", cam.name));
                // The library's pixel convention is half a pixel off OpenCV's.
                let centre = nalgebra::Vector2::new(d.center[0] - 0.5, d.center[1] - 0.5);
                assert!(
                    (centre - at).norm() < 1.0,
                    "{}: tag {id} at {centre}, projects to {at}",
                    cam.name
                );
            }
            assert!(
                !found.iter().any(|d| d.id == 201),
                "the right arm's tag is not drawn"
            );
        }
    }
}
