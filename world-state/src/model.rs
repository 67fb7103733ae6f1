//! The shared model of a cell: components, arms and the identifiers every
//! process uses for them.

use std::fmt;

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use crate::feature::{pose_feature, Feature};
use crate::workspace::Workspace;

/// Index of a component in its scenario (stable across processes that load
/// the same scenario).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ComponentId(pub u16);

/// Index of an arm in its scenario. Lower ids win exact ties in the
/// decentralised conflict rule (see `docs/method.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ArmId(pub u16);

impl fmt::Display for ComponentId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "c{}", self.0)
    }
}

impl fmt::Display for ArmId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "arm{}", self.0)
    }
}

/// What a component is. Both are cuboids in the simulation; the kind is
/// reported and lets scenarios and tools tell beams from pins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ComponentKind {
    /// A RAMP-style beam.
    Beam,
    /// A pin joining two beams.
    Pin,
}

impl fmt::Display for ComponentKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Beam => "beam",
            Self::Pin => "pin",
        })
    }
}

/// A component of the assembly and its goal pose `c*`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentSpec {
    /// Stable id (index in the scenario).
    pub id: ComponentId,
    /// Human name from the scenario file.
    pub name: String,
    /// Beam or pin.
    pub kind: ComponentKind,
    /// Full extents of the cuboid along its local x, y, z axes, m.
    pub size: Vector3<f64>,
    /// Goal pose `c*_n`.
    pub goal: Isometry3<f64>,
    /// Fixed initial pose; `None` means "randomised around the goal".
    pub start: Option<Isometry3<f64>>,
}

impl ComponentSpec {
    /// Half extents of the cuboid, m.
    #[must_use]
    pub fn half_extents(&self) -> Vector3<f64> {
        self.size / 2.0
    }

    /// The goal in universal-joint features `c̃*`.
    #[must_use]
    pub fn goal_feature(&self) -> Feature {
        pose_feature(&self.goal)
    }
}

/// How an arm is mounted, for a bridge that drives it in joint space: the
/// arm model and the pose of its base in the table frame (scenario
/// `[arm.mount]`, `docs/kinova.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmMount {
    /// The arm model's name; `gen3-robotiq-2f85` is the one built in.
    pub model: String,
    /// Base pose in the table frame.
    pub base: Isometry3<f64>,
    /// An AprilTag fixed to the gripper, for calibrating the base
    /// (scenario `[arm.mount] tool_tag`); `None`: the arm carries none.
    pub tool_tag: Option<crate::scenario::ToolTagSpec>,
}

/// An arm (one hand) of the cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmSpec {
    /// Stable id (index in the scenario).
    pub id: ArmId,
    /// Name, e.g. `left`.
    pub name: String,
    /// Hand pose at start, also the pose an idle hand returns to.
    pub home: Isometry3<f64>,
    /// The assigned workspace set `H_i` the hand is constrained to.
    pub workspace: Workspace,
    /// Everything the hand can physically reach (a superset of
    /// `workspace`); what an arm may grow into when its peers are gone.
    pub reachable: Workspace,
    /// The arm's model and base pose; `None`: the hand is an abstract point
    /// (the paper's simulation), driven in Cartesian space.
    pub mount: Option<ArmMount>,
}

/// Live state of one component, as world-state publishes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ComponentState {
    /// Which component.
    pub id: ComponentId,
    /// Measured pose `c_n`.
    pub pose: Isometry3<f64>,
    /// Goal pose `c*_n`.
    pub goal: Isometry3<f64>,
    /// The arm whose closed gripper carries it, if any.
    pub held_by: Option<ArmId>,
}

/// Whether every coordinate of a pose is a finite number and the rotation is
/// a unit quaternion; anything else is rejected at the edges of the system.
#[must_use]
pub fn pose_is_finite(pose: &Isometry3<f64>) -> bool {
    // A quaternion with a non-finite coordinate has a non-finite norm and
    // fails the unit test by itself. The planner asks this of its hand and
    // parts every tick.
    let t = pose.translation.vector;
    t.x.is_finite()
        && t.y.is_finite()
        && t.z.is_finite()
        && (pose.rotation.coords.norm() - 1.0).abs() < 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Quaternion, Translation3, UnitQuaternion};
    use proptest::prelude::*;

    /// The test as written first: every coordinate finite, a unit rotation.
    fn plainly_finite(pose: &Isometry3<f64>) -> bool {
        let q = pose.rotation.coords;
        pose.translation.vector.iter().all(|v| v.is_finite())
            && q.iter().all(|v| v.is_finite())
            && (q.norm() - 1.0).abs() < 1e-6
    }

    fn coordinate() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => -10.0..10.0f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => Just(f64::MAX),
            1 => Just(-f64::MAX),
        ]
    }

    proptest! {
        #[test]
        fn the_cheap_finiteness_test_agrees_with_the_plain_one(
            t in prop::array::uniform3(coordinate()),
            q in prop::array::uniform4(coordinate()),
            unit in any::<bool>(),
        ) {
            let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
            // Half the cases a unit quaternion (normalised when it can be).
            let rotation = if unit && raw.norm().is_finite() && raw.norm() > 0.0 {
                UnitQuaternion::from_quaternion(raw)
            } else {
                UnitQuaternion::new_unchecked(raw)
            };
            let pose = Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rotation);
            prop_assert_eq!(pose_is_finite(&pose), plainly_finite(&pose));
        }
    }
}
