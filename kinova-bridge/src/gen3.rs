//! The arm model: a serial chain of seven revolute joints (the Kinova Gen3
//! 7-DoF with a Robotiq 2F-85, `models/gen3-7dof-robotiq-2f85.toml`), its
//! forward kinematics and geometric Jacobian. Pure math over plain data: no
//! I/O (the model is parsed from text), no allocation per call.

use nalgebra::{Isometry3, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;

/// Degrees of freedom of the arm.
pub const DOF: usize = 7;

/// A joint configuration, rad, `joint_1` first.
pub type Joints = SVector<f64, DOF>;

/// The geometric Jacobian of the tool point: rows 0-2 the linear velocity,
/// rows 3-5 the angular velocity, both in the base frame; one column per
/// joint.
pub type Jacobian = SMatrix<f64, 6, DOF>;

/// Kinova's named "Home" configuration (0°, 15°, 180°, 230°, 0°, 55°, 90°,
/// as the MoveIt config writes it in radians): the posture the IK prefers.
#[allow(clippy::approx_constant)] // Kinova's rounded values, not π.
pub const HOME: [f64; DOF] = [0.0, 0.26, 3.14, -2.27, 0.0, 0.96, 1.57];

/// Kinova's named "Retract" configuration.
#[allow(clippy::approx_constant)] // Kinova's rounded values, not π.
pub const RETRACT: [f64; DOF] = [0.0, -0.35, 3.14, -2.54, 0.0, -0.87, 1.57];

/// The model file shipped with the bridge: Kinova Gen3 7-DoF with a Robotiq
/// 2F-85 (sources in the file).
pub const GEN3_ROBOTIQ_2F85: &str = include_str!("../models/gen3-7dof-robotiq-2f85.toml");

/// A model file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Not TOML of the model's shape.
    #[error("arm model {origin}: {message}")]
    Parse {
        /// File path or `<built-in>`.
        origin: String,
        /// The parser's message, naming the key.
        message: String,
    },
    /// A value out of range.
    #[error("arm model {origin}: field `{field}` {reason}")]
    Invalid {
        /// File path or `<built-in>`.
        origin: String,
        /// The offending field, e.g. `joint[1].lower`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// One revolute joint about its local z axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Its name on the controller, e.g. `joint_1`.
    pub name: String,
    /// Fixed transform from the parent link to the joint frame.
    pub origin: Isometry3<f64>,
    /// Position range, rad; `None` for a joint that turns without limit.
    pub range: Option<(f64, f64)>,
    /// The actuator's speed limit, rad/s.
    pub max_speed: f64,
    /// The speed the bridge commands at most, rad/s.
    pub planning_speed: f64,
    /// The acceleration the bridge commands at most, rad/s².
    pub planning_accel: f64,
}

/// The arm: base to flange through seven joints, then the tool point.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    /// Human-readable name.
    pub name: String,
    /// The joints, `joint_1` first.
    pub joints: [Joint; DOF],
    /// Last link to the flange (`end_effector_link`).
    pub flange: Isometry3<f64>,
    /// Flange to the grasp point (the 2F-85's `tool_frame`).
    pub tool: Isometry3<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFrame {
    xyz: [f64; 3],
    rpy: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoint {
    name: String,
    xyz: [f64; 3],
    rpy: [f64; 3],
    lower: Option<f64>,
    upper: Option<f64>,
    max_speed: f64,
    planning_speed: f64,
    planning_accel: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    name: String,
    flange: RawFrame,
    tool: [f64; 3],
    joint: Vec<RawJoint>,
}

/// `Trans(xyz) · RPY(r, p, y)`, the URDF origin convention (fixed axes:
/// `Rz(y) Ry(p) Rx(r)`).
#[must_use]
pub fn urdf_origin(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2])),
    )
}

impl ArmModel {
    /// The shipped Gen3 model.
    ///
    /// # Errors
    /// Never for the shipped file (a test parses it); the error is kept so a
    /// broken build of the file is reported, not a panic.
    pub fn gen3() -> Result<Self, ModelError> {
        Self::parse(GEN3_ROBOTIQ_2F85, "<built-in gen3-7dof-robotiq-2f85>")
    }

    /// Parse a model file; `origin` names it in errors.
    ///
    /// # Errors
    /// [`ModelError`] naming the key or field.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ModelError> {
        let raw: RawModel = toml::from_str(text).map_err(|e| ModelError::Parse {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        let fail = |field: String, reason: &str| ModelError::Invalid {
            origin: origin.to_owned(),
            field,
            reason: reason.to_owned(),
        };
        let finite = |field: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(fail(field.to_owned(), "must contain only finite numbers"))
            }
        };
        finite("flange.xyz", &raw.flange.xyz)?;
        finite("flange.rpy", &raw.flange.rpy)?;
        finite("tool", &raw.tool)?;
        if raw.joint.len() != DOF {
            return Err(fail(
                "joint".into(),
                &format!("must list exactly {DOF} joints (got {})", raw.joint.len()),
            ));
        }
        let mut joints = Vec::with_capacity(DOF);
        for (i, j) in raw.joint.into_iter().enumerate() {
            let field = |name: &str| format!("joint[{i}].{name}");
            finite(&field("xyz"), &j.xyz)?;
            finite(&field("rpy"), &j.rpy)?;
            let range = match (j.lower, j.upper) {
                (None, None) => None,
                (Some(lo), Some(hi)) if lo.is_finite() && hi.is_finite() && lo < hi => {
                    Some((lo, hi))
                }
                (Some(_), Some(_)) => {
                    return Err(fail(field("lower"), "must be finite and below `upper`"))
                }
                _ => {
                    return Err(fail(
                        field("lower"),
                        "needs both `lower` and `upper`, or neither",
                    ))
                }
            };
            for (name, v) in [
                ("max_speed", j.max_speed),
                ("planning_speed", j.planning_speed),
                ("planning_accel", j.planning_accel),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(fail(field(name), "must be a positive number"));
                }
            }
            if j.planning_speed > j.max_speed {
                return Err(fail(field("planning_speed"), "must not exceed `max_speed`"));
            }
            joints.push(Joint {
                name: j.name,
                origin: urdf_origin(j.xyz, j.rpy),
                range,
                max_speed: j.max_speed,
                planning_speed: j.planning_speed,
                planning_accel: j.planning_accel,
            });
        }
        let joints: [Joint; DOF] = joints
            .try_into()
            .map_err(|_| fail("joint".into(), "must list exactly 7 joints"))?;
        Ok(Self {
            name: raw.name,
            joints,
            flange: urdf_origin(raw.flange.xyz, raw.flange.rpy),
            tool: Translation3::new(raw.tool[0], raw.tool[1], raw.tool[2]).into(),
        })
    }

    /// The frame of every joint after its rotation (`F_i`, base frame),
    /// then the flange and the tool point.
    #[must_use]
    pub fn frames(&self, q: &Joints) -> [Isometry3<f64>; DOF + 2] {
        let mut frames = [Isometry3::identity(); DOF + 2];
        let mut t = Isometry3::identity();
        for (i, joint) in self.joints.iter().enumerate() {
            t = t * joint.origin * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i]);
            frames[i] = t;
        }
        frames[DOF] = t * self.flange;
        frames[DOF + 1] = frames[DOF] * self.tool;
        frames
    }

    /// Forward kinematics: the tool point's pose in the base frame.
    #[must_use]
    pub fn fk(&self, q: &Joints) -> Isometry3<f64> {
        self.frames(q)[DOF + 1]
    }

    /// The geometric Jacobian of the tool point at `q`: column `i` is
    /// `(z_i × (p_tool − p_i), z_i)` for joint `i`'s axis `z_i` through `p_i`.
    #[must_use]
    pub fn jacobian(&self, q: &Joints) -> Jacobian {
        let frames = self.frames(q);
        Self::jacobian_of(&frames)
    }

    /// [`Self::jacobian`] from frames already computed.
    #[must_use]
    pub fn jacobian_of(frames: &[Isometry3<f64>; DOF + 2]) -> Jacobian {
        let tool = frames[DOF + 1].translation.vector;
        let mut j = Jacobian::zeros();
        for (i, f) in frames.iter().take(DOF).enumerate() {
            let z = f.rotation * Vector3::z();
            let v = z.cross(&(tool - f.translation.vector));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }

    /// Whether every joint is finite and inside its range.
    #[must_use]
    pub fn within_limits(&self, q: &Joints) -> bool {
        self.joints
            .iter()
            .zip(q.iter())
            .all(|(j, &v)| v.is_finite() && j.range.is_none_or(|(lo, hi)| (lo..=hi).contains(&v)))
    }

    /// `q` with every limited joint clamped into its range.
    #[must_use]
    pub fn clamp(&self, q: &Joints) -> Joints {
        let mut out = *q;
        for (v, j) in out.iter_mut().zip(&self.joints) {
            if let Some((lo, hi)) = j.range {
                *v = v.clamp(lo, hi);
            }
        }
        out
    }

    /// Whether joint `i` turns without limit (1, 3, 5 and 7 on the Gen3).
    /// ros2_kortex reports such a joint wrapped to [-π, π].
    #[must_use]
    pub fn continuous(&self, i: usize) -> bool {
        self.joints.get(i).is_some_and(|j| j.range.is_none())
    }

    /// Joints read wrapped to [-π, π] (as the Gen3's driver reports every
    /// joint), made continuous: each continuous joint is taken at the
    /// representative `measured + 2πk` nearest `reference` (the last state
    /// the bridge knew), so a joint 3 at Home read as -3.14 instead of 3.14
    /// is the same angle, not a full turn away. Limited joints are as read.
    #[must_use]
    pub fn unwrap_near(&self, measured: &Joints, reference: &Joints) -> Joints {
        Joints::from_fn(|i, _| {
            let m = measured[i];
            if self.continuous(i) && reference[i].is_finite() {
                reference[i] + world_state::wrap_angle(m - reference[i])
            } else {
                m
            }
        })
    }

    /// The joint names, prefixed (e.g. `left_joint_1` with prefix `left_`).
    #[must_use]
    pub fn joint_names(&self, prefix: &str) -> [String; DOF] {
        std::array::from_fn(|i| format!("{prefix}{}", self.joints[i].name))
    }
}

#[cfg(test)]
#[allow(clippy::approx_constant)] // docs/hardware-facts.md's values (0.4342 m is not log10(e))
mod tests {
    use super::*;

    fn model() -> ArmModel {
        ArmModel::gen3().expect("shipped model parses")
    }

    fn close(p: Vector3<f64>, want: [f64; 3], tol: f64) {
        let w = Vector3::from(want);
        assert!((p - w).norm() < tol, "{p:?} vs {w:?}");
    }

    #[test]
    fn forward_kinematics_meets_the_sanity_values_of_the_hardware_notes() {
        // Flange and tool point at three named states, from ros2_kortex's
        // `kortex_description/arms/gen3/7dof/urdf/gen3_macro.xacro` chained by hand.
        let m = model();
        let cases = [
            (
                Joints::zeros(),
                [0.0, -0.0249, 1.1874],
                [0.0, -0.0249, 1.3074],
            ),
            (
                Joints::from(HOME),
                [0.4561, 0.0020, 0.4342],
                [0.5761, 0.0022, 0.4343],
            ),
            (
                Joints::from(RETRACT),
                [0.1253, 0.0016, 0.3307],
                [0.1351, 0.0015, 0.2111],
            ),
        ];
        for (q, flange, tool) in cases {
            let frames = m.frames(&q);
            close(frames[DOF].translation.vector, flange, 1e-4);
            close(m.fk(&q).translation.vector, tool, 1e-4);
        }
        // Home's flange orientation: rpy ≈ (90°, 0°, 90°).
        let home = m.frames(&Joints::from(HOME))[DOF];
        let (r, p, y) = home.rotation.euler_angles();
        assert!((r.to_degrees() - 90.0).abs() < 1.0, "{r}");
        assert!(p.to_degrees().abs() < 1.0, "{p}");
        assert!((y.to_degrees() - 90.0).abs() < 1.0, "{y}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = model();
        let q = Joints::from([0.3, -0.7, 1.1, 1.9, -0.4, 0.8, -2.0]);
        let j = m.jacobian(&q);
        let h = 1e-6;
        let t0 = m.fk(&q);
        for i in 0..DOF {
            let mut qp = q;
            qp[i] += h;
            let mut qm = q;
            qm[i] -= h;
            let (tp, tm) = (m.fk(&qp), m.fk(&qm));
            let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            // Angular velocity from the rotation difference, in the base frame.
            let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
            for k in 0..3 {
                assert!(
                    (j[(k, i)] - v[k]).abs() < 1e-6,
                    "v {k},{i}: {} vs {}",
                    j[(k, i)],
                    v[k]
                );
                assert!((j[(k + 3, i)] - w[k]).abs() < 1e-6, "w {k},{i}");
            }
        }
        assert!(t0.translation.vector.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn limits_and_names_come_from_the_file() {
        let m = model();
        assert_eq!(m.joints[1].range, Some((-2.24, 2.24)));
        assert_eq!(m.joints[0].range, None);
        assert!(m.within_limits(&Joints::zeros()));
        let mut q = Joints::zeros();
        q[3] = 3.0;
        assert!(!m.within_limits(&q));
        assert_eq!(m.clamp(&q)[3], 2.57);
        q[3] = f64::NAN;
        assert!(!m.within_limits(&q));
        assert_eq!(m.joint_names("left_")[6], "left_joint_7");
    }

    #[test]
    fn a_broken_model_file_is_an_error_naming_the_field() {
        let bad = GEN3_ROBOTIQ_2F85.replacen("lower = -2.24", "lower = 2.5", 1);
        let e = ArmModel::parse(&bad, "bad.toml").expect_err("lower above upper");
        assert!(e.to_string().contains("joint[1].lower"), "{e}");
        let bad = GEN3_ROBOTIQ_2F85.replacen("planning_speed = 0.8727", "planning_speed = 3.0", 1);
        let e = ArmModel::parse(&bad, "bad.toml").expect_err("planning above max");
        assert!(e.to_string().contains("joint[0].planning_speed"), "{e}");
        let e = ArmModel::parse("name = 3", "bad.toml").expect_err("not a model");
        assert!(e.to_string().contains("bad.toml"), "{e}");
        let (one_less, _) = GEN3_ROBOTIQ_2F85.rsplit_once("[[joint]]").expect("split");
        let e = ArmModel::parse(one_less, "bad.toml").expect_err("six joints");
        assert!(e.to_string().contains("exactly 7"), "{e}");
    }
}
