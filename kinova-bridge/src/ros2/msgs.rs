//! The ROS 2 message types the bridge exchanges with ros2_kortex, field for
//! field as their `.msg` files define them (ROS 2 Jazzy), so that serde and
//! CDR lay them out as rosidl does. One definition each.

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0..1e9.
    pub nanosec: u32,
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0..1e9.
    pub nanosec: u32,
}

impl Duration {
    /// From seconds (finite, non-negative, below 2³¹ s); `None` otherwise.
    #[must_use]
    pub fn from_secs(s: f64) -> Option<Self> {
        if !(s.is_finite() && (0.0..2_147_483_647.0).contains(&s)) {
            return None;
        }
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let (sec, nanosec) = (s.floor() as i32, ((s - s.floor()) * 1e9).round() as u32);
        Some(if nanosec >= 1_000_000_000 {
            Self {
                sec: sec + 1,
                nanosec: 0,
            }
        } else {
            Self { sec, nanosec }
        })
    }
}

impl Time {
    /// From nanoseconds since the epoch; `None` past the year 2038.
    #[must_use]
    pub fn from_nanos(ns: u64) -> Option<Self> {
        let sec = i32::try_from(ns / 1_000_000_000).ok()?;
        let nanosec = u32::try_from(ns % 1_000_000_000).ok()?;
        Some(Self { sec, nanosec })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// Stamp.
    pub stamp: Time,
    /// Frame.
    pub frame_id: String,
}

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
