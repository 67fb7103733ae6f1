//! The ROS 2 message types the bridge exchanges with ros2_kortex, field for
//! field as their `.msg` files define them (ROS 2 Jazzy), so that serde and
//! CDR lay them out as rosidl does. One definition each.

use serde::{Deserialize, Serialize};

pub use bus::ros2::msgs::{Duration, Header, Time};

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    /// Positions, rad.
    pub positions: Vec<f64>,
    /// Velocities, rad/s (empty or one per joint).
    pub velocities: Vec<f64>,
    /// Accelerations, rad/s².
    pub accelerations: Vec<f64>,
    /// Efforts.
    pub effort: Vec<f64>,
    /// When to be there, from the trajectory's start.
    pub time_from_start: Duration,
}

/// `trajectory_msgs/msg/JointTrajectory`: what
/// `joint_trajectory_controller/joint_trajectory` subscribes to.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectory {
    /// Header (a zero stamp means "start now").
    pub header: Header,
    /// Joint names, in the order of every point's arrays.
    pub joint_names: Vec<String>,
    /// Points.
    pub points: Vec<JointTrajectoryPoint>,
}

/// `sensor_msgs/msg/JointState`: what `joint_state_broadcaster` publishes on
/// `joint_states`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad.
    pub position: Vec<f64>,
    /// Velocities, rad/s.
    pub velocity: Vec<f64>,
    /// Efforts.
    pub effort: Vec<f64>,
}

/// `unique_identifier_msgs/msg/UUID`: an action goal's id (`uint8[16]`, a
/// fixed array: sixteen bytes, no length).
pub type Uuid = [u8; 16];

/// An action's `_SendGoal` request: the goal and the id the client gave it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SendGoalRequest<G> {
    /// Goal id.
    pub goal_id: Uuid,
    /// Goal.
    pub goal: G,
}

/// An action's `_SendGoal` response.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SendGoalResponse {
    /// Whether the server took the goal.
    pub accepted: bool,
    /// When it did.
    pub stamp: Time,
}

/// An action's `_GetResult` request.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct GetResultRequest {
    /// Goal id.
    pub goal_id: Uuid,
}

/// An action's `_GetResult` response: the goal's final status
/// ([`goal_status`]) and its result.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GetResultResponse<R> {
    /// Final status.
    pub status: i8,
    /// Result.
    pub result: R,
}

/// `action_msgs/msg/GoalStatus` values.
pub mod goal_status {
    /// Unknown (also: no such goal).
    pub const UNKNOWN: i8 = 0;
    /// Accepted, not yet executing.
    pub const ACCEPTED: i8 = 1;
    /// Executing.
    pub const EXECUTING: i8 = 2;
    /// Being canceled.
    pub const CANCELING: i8 = 3;
    /// Done.
    pub const SUCCEEDED: i8 = 4;
    /// Canceled.
    pub const CANCELED: i8 = 5;
    /// Aborted by the server (e.g. preempted, or stalled where stalling is
    /// not allowed).
    pub const ABORTED: i8 = 6;
}

/// `control_msgs/action/ParallelGripperCommand` goal (ROS 2 Jazzy and
/// later): the gripper joint's name and position.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ParallelGripperGoal {
    /// Command: `name` the gripper joint(s), `position` where to go;
    /// velocity and effort optional (empty).
    pub command: JointState,
}

/// `control_msgs/action/ParallelGripperCommand` result.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ParallelGripperResult {
    /// The gripper's state at the end.
    pub state: JointState,
    /// Exerting its effort limit without moving (holding a part).
    pub stalled: bool,
    /// At the commanded position.
    pub reached_goal: bool,
}

/// `control_msgs/msg/GripperCommand`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct GripperCommand {
    /// Where to go.
    pub position: f64,
    /// Effort limit; 0 or negative: none.
    pub max_effort: f64,
}

/// `control_msgs/action/GripperCommand` goal (ROS 2 Humble's gripper action).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct GripperCommandGoal {
    /// Command.
    pub command: GripperCommand,
}

/// `control_msgs/action/GripperCommand` result.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct GripperCommandResult {
    /// Position at the end.
    pub position: f64,
    /// Effort at the end.
    pub effort: f64,
    /// Exerting its effort limit without moving (holding a part).
    pub stalled: bool,
    /// At the commanded position.
    pub reached_goal: bool,
}

/// `example_interfaces/msg/Bool`: the fault controller's `internal_fault`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Bool {
    /// The value.
    pub data: bool,
}

/// `example_interfaces/srv/Trigger_Request`: empty in its `.srv`, so rosidl
/// gives it one placeholder byte.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TriggerRequest {
    /// rosidl's `structure_needs_at_least_one_member`, always 0.
    pub structure_needs_at_least_one_member: u8,
}

/// `example_interfaces/srv/Trigger_Response`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TriggerResponse {
    /// Whether the call did what it was for.
    pub success: bool,
    /// The server's word on it.
    pub message: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gen3::HOME;
    use crate::ros2::cdr::{decode, encode, CdrError, HEADER_BE, MAX_PAYLOAD};

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
            .collect()
    }

    /// Reference bytes made with Python `rosbags` 0.11.9 (Jazzy type store), an independent CDR
    /// library (rosbags, ROS 2 Jazzy type store).
    const TRAJECTORY_AT_HOME: &str = "000100000000000000000000010000000000000007000000080000006a6f696e745f3100080000006a6f696e745f3200080000006a6f696e745f3300080000006a6f696e745f3400080000006a6f696e745f3500080000006a6f696e745f3600080000006a6f696e745f370001000000070000000000000000000000a4703d0ad7a3d03f1f85eb51b81e0940295c8fc2f52802c00000000000000000b81e85eb51b8ee3f1f85eb51b81ef93f0000000000000000000000000000000000e1f505";

    fn at_home() -> JointTrajectory {
        JointTrajectory {
            joint_names: (1..=7).map(|i| format!("joint_{i}")).collect(),
            points: vec![JointTrajectoryPoint {
                positions: HOME.to_vec(),
                time_from_start: Duration::from_secs(0.1).expect("duration"),
                ..JointTrajectoryPoint::default()
            }],
            ..JointTrajectory::default()
        }
    }

    #[test]
    fn a_joint_trajectory_encodes_to_the_reference_bytes() {
        let bytes = encode(&at_home()).expect("encode");
        assert_eq!(bytes.len(), 192);
        assert_eq!(bytes, hex(TRAJECTORY_AT_HOME));
        let back: JointTrajectory = decode(&bytes).expect("decode");
        assert_eq!(back, at_home());
    }

    #[test]
    fn a_joint_state_round_trips_in_both_byte_orders() {
        let js = JointState {
            name: vec!["joint_1".into(), "joint_2".into()],
            position: vec![0.5, -1.25],
            velocity: vec![0.0, 0.1],
            ..JointState::default()
        };
        let le = encode(&js).expect("encode");
        assert_eq!(decode::<JointState>(&le).expect("decode"), js);
        let mut be = HEADER_BE.to_vec();
        be.extend(cdr_encoding::to_vec::<_, byteorder::BigEndian>(&js).expect("be"));
        assert_eq!(decode::<JointState>(&be).expect("decode be"), js);
    }

    #[test]
    fn malformed_payloads_are_errors_not_panics() {
        let good = encode(&at_home()).expect("encode");
        for cut in [0, 3, 4, 10, 50, 191] {
            assert!(
                decode::<JointTrajectory>(&good[..cut]).is_err(),
                "cut at {cut}"
            );
        }
        let mut xcdr2 = good.clone();
        xcdr2[1] = 0x07;
        assert!(matches!(
            decode::<JointTrajectory>(&xcdr2),
            Err(CdrError::Encapsulation(_))
        ));
        // A sequence claiming four billion names.
        let mut huge = good;
        huge[20..24].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<JointTrajectory>(&huge).is_err());
        assert!(matches!(
            decode::<JointState>(&vec![0u8; MAX_PAYLOAD + 1]),
            Err(CdrError::Size { .. })
        ));
    }
}
