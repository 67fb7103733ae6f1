//! The gripper's action, `robotiq_gripper_controller/gripper_cmd`, as bytes:
//! control_msgs' `ParallelGripperCommand` (ROS 2 Jazzy and later; the goal
//! is a `sensor_msgs/JointState` naming the gripper joint) or
//! `GripperCommand` (Humble's; a position and an effort limit). An action is
//! not an rmw entity: the client calls the services `_action/send_goal`
//! (goal id and goal → accepted) and `_action/get_result` (goal id → final
//! status and result; the server answers when the goal ends), both keyed as
//! rmw_zenoh keys services ([`super::keys::service_key`]). Both sides of the
//! exchange live here, the client's for the bridge and the server's for the
//! ros2_kortex stand-in of the tests. Pure: bytes in, bytes out.

use super::keys::{self, RosType};
use super::msgs::{
    goal_status, GetResultRequest, GetResultResponse, GripperCommand, GripperCommandGoal,
    GripperCommandResult, JointState, ParallelGripperGoal, ParallelGripperResult, SendGoalRequest,
    SendGoalResponse, Time, Uuid,
};
use super::{decode, encode, CdrError};

/// The Robotiq 2F-85's knuckle joint, as ros2_kortex names it (after the
/// arm's prefix).
pub const GRIPPER_JOINT: &str = "robotiq_85_left_knuckle_joint";
/// The knuckle's position when open, rad (`ros2-zenoh.md`).
pub const OPEN: f64 = 0.0;
/// The knuckle's position when closed, rad.
pub const CLOSED: f64 = 0.8;
/// The action's name under the arm's namespace.
pub const ACTION: &str = "robotiq_gripper_controller/gripper_cmd";

/// Which control_msgs action the gripper controller serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum GripperAction {
    /// `control_msgs/action/ParallelGripperCommand` (Jazzy and later).
    #[default]
    Parallel,
    /// `control_msgs/action/GripperCommand` (Humble).
    GripperCommand,
}

/// How a gripper goal ended, from its `get_result` response.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperOutcome {
    /// [`goal_status`] value.
    pub status: i8,
    /// The gripper's position at the end.
    pub position: f64,
    /// Stopped at its effort limit without reaching the position: holding
    /// something.
    pub stalled: bool,
    /// At the commanded position.
    pub reached_goal: bool,
}

impl GripperOutcome {
    /// Whether the gripper did what it was asked: reached the position, or
    /// (closing on a part) stalled on it.
    #[must_use]
    pub fn done(&self) -> bool {
        self.status == goal_status::SUCCEEDED || self.stalled
    }
}

/// A goal a server received.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedGoal {
    /// Its id.
    pub goal_id: Uuid,
    /// The joint it names (`GripperCommand` names none: empty).
    pub joint: String,
    /// The position asked for.
    pub position: f64,
}

impl GripperAction {
    /// The `_SendGoal` service's type.
    #[must_use]
    pub fn send_goal_type(self) -> RosType {
        match self {
            Self::Parallel => keys::PARALLEL_GRIPPER_SEND_GOAL,
            Self::GripperCommand => keys::GRIPPER_COMMAND_SEND_GOAL,
        }
    }

    /// The `_GetResult` service's type.
    #[must_use]
    pub fn get_result_type(self) -> RosType {
        match self {
            Self::Parallel => keys::PARALLEL_GRIPPER_GET_RESULT,
            Self::GripperCommand => keys::GRIPPER_COMMAND_GET_RESULT,
        }
    }

    /// A `send_goal` request: move `joint` to `position`.
    ///
    /// # Errors
    /// A non-finite position, or CDR failing.
    pub fn goal_request(
        self,
        goal_id: Uuid,
        joint: &str,
        position: f64,
    ) -> Result<Vec<u8>, CdrError> {
        if !position.is_finite() {
            return Err(CdrError::Codec("non-finite gripper position".into()));
        }
        match self {
            Self::Parallel => encode(&SendGoalRequest {
                goal_id,
                goal: ParallelGripperGoal {
                    command: JointState {
                        name: vec![joint.to_owned()],
                        position: vec![position],
                        ..JointState::default()
                    },
                },
            }),
            Self::GripperCommand => encode(&SendGoalRequest {
                goal_id,
                goal: GripperCommandGoal {
                    command: GripperCommand {
                        position,
                        max_effort: 0.0,
                    },
                },
            }),
        }
    }

    /// The goal in a `send_goal` request (the server's side).
    ///
    /// # Errors
    /// Bad CDR, or a `ParallelGripperCommand` whose command does not name
    /// exactly one joint with one position.
    pub fn received_goal(self, request: &[u8]) -> Result<ReceivedGoal, CdrError> {
        match self {
            Self::Parallel => {
                let r: SendGoalRequest<ParallelGripperGoal> = decode(request)?;
                let (Some(joint), [position]) = (
                    r.goal.command.name.first(),
                    r.goal.command.position.as_slice(),
                ) else {
                    return Err(CdrError::Codec(format!(
                        "{} names and {} positions, not one of each",
                        r.goal.command.name.len(),
                        r.goal.command.position.len()
                    )));
                };
                Ok(ReceivedGoal {
                    goal_id: r.goal_id,
                    joint: joint.clone(),
                    position: *position,
                })
            }
            Self::GripperCommand => {
                let r: SendGoalRequest<GripperCommandGoal> = decode(request)?;
                Ok(ReceivedGoal {
                    goal_id: r.goal_id,
                    joint: String::new(),
                    position: r.goal.command.position,
                })
            }
        }
    }

    /// A `get_result` request for `goal_id`.
    ///
    /// # Errors
    /// CDR failing.
    pub fn result_request(self, goal_id: Uuid) -> Result<Vec<u8>, CdrError> {
        encode(&GetResultRequest { goal_id })
    }

    /// The outcome in a `get_result` response.
    ///
    /// # Errors
    /// Bad CDR, or a `ParallelGripperCommand` state without a position.
    pub fn outcome(self, response: &[u8]) -> Result<GripperOutcome, CdrError> {
        match self {
            Self::Parallel => {
                let r: GetResultResponse<ParallelGripperResult> = decode(response)?;
                let position =
                    r.result.state.position.first().copied().ok_or_else(|| {
                        CdrError::Codec("gripper result without a position".into())
                    })?;
                Ok(GripperOutcome {
                    status: r.status,
                    position,
                    stalled: r.result.stalled,
                    reached_goal: r.result.reached_goal,
                })
            }
            Self::GripperCommand => {
                let r: GetResultResponse<GripperCommandResult> = decode(response)?;
                Ok(GripperOutcome {
                    status: r.status,
                    position: r.result.position,
                    stalled: r.result.stalled,
                    reached_goal: r.result.reached_goal,
                })
            }
        }
    }

    /// A `get_result` response (the server's side).
    ///
    /// # Errors
    /// CDR failing.
    pub fn result_response(
        self,
        joint: &str,
        outcome: &GripperOutcome,
    ) -> Result<Vec<u8>, CdrError> {
        match self {
            Self::Parallel => encode(&GetResultResponse {
                status: outcome.status,
                result: ParallelGripperResult {
                    state: JointState {
                        name: vec![joint.to_owned()],
                        position: vec![outcome.position],
                        ..JointState::default()
                    },
                    stalled: outcome.stalled,
                    reached_goal: outcome.reached_goal,
                },
            }),
            Self::GripperCommand => encode(&GetResultResponse {
                status: outcome.status,
                result: GripperCommandResult {
                    position: outcome.position,
                    effort: 0.0,
                    stalled: outcome.stalled,
                    reached_goal: outcome.reached_goal,
                },
            }),
        }
    }
}

/// Whether a `send_goal` response accepted the goal.
///
/// # Errors
/// Bad CDR.
pub fn accepted(response: &[u8]) -> Result<bool, CdrError> {
    decode::<SendGoalResponse>(response).map(|r| r.accepted)
}

/// A `send_goal` response (the server's side).
///
/// # Errors
/// CDR failing.
pub fn goal_response(accepted: bool, stamp: Time) -> Result<Vec<u8>, CdrError> {
    encode(&SendGoalResponse { accepted, stamp })
}

/// The request id of a `get_result` request (the server's side).
///
/// # Errors
/// Bad CDR.
pub fn result_goal_id(request: &[u8]) -> Result<Uuid, CdrError> {
    decode::<GetResultRequest>(request).map(|r| r.goal_id)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ID: Uuid = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16];

    #[test]
    fn a_parallel_gripper_goal_is_laid_out_as_cdr_lays_out_its_fields() {
        let bytes = GripperAction::Parallel
            .goal_request(ID, "left_robotiq_85_left_knuckle_joint", CLOSED)
            .expect("encode");
        // Header, then the UUID's sixteen bytes with no length, then the
        // JointState: stamp (8), empty frame id (u32 1 + NUL), one name.
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(&bytes[4..20], &ID);
        assert_eq!(&bytes[20..28], &[0; 8]);
        assert_eq!(&bytes[28..33], &[1, 0, 0, 0, 0]);
        let goal = GripperAction::Parallel
            .received_goal(&bytes)
            .expect("decode");
        assert_eq!(
            goal,
            ReceivedGoal {
                goal_id: ID,
                joint: "left_robotiq_85_left_knuckle_joint".into(),
                position: CLOSED,
            }
        );
    }

    #[test]
    fn both_actions_round_trip_goal_and_outcome() {
        for action in [GripperAction::Parallel, GripperAction::GripperCommand] {
            let goal = action
                .received_goal(
                    &action
                        .goal_request(ID, GRIPPER_JOINT, OPEN)
                        .expect("encode"),
                )
                .expect("decode");
            assert_eq!(goal.goal_id, ID);
            assert!((goal.position - OPEN).abs() < f64::EPSILON);
            let outcome = GripperOutcome {
                status: goal_status::ABORTED,
                position: 0.61,
                stalled: true,
                reached_goal: false,
            };
            let back = action
                .outcome(
                    &action
                        .result_response(GRIPPER_JOINT, &outcome)
                        .expect("encode"),
                )
                .expect("decode");
            assert_eq!(back, outcome);
            assert!(back.done(), "stalled on a part counts as closed");
            assert_eq!(
                result_goal_id(&action.result_request(ID).expect("encode")).expect("decode"),
                ID
            );
        }
        assert!(accepted(&goal_response(true, Time::default()).expect("encode")).expect("decode"));
        assert!(
            !accepted(&goal_response(false, Time::default()).expect("encode")).expect("decode")
        );
    }

    #[test]
    fn bad_goals_and_results_are_errors_not_panics() {
        assert!(GripperAction::Parallel
            .goal_request(ID, GRIPPER_JOINT, f64::NAN)
            .is_err());
        let empty = encode(&SendGoalRequest {
            goal_id: ID,
            goal: ParallelGripperGoal::default(),
        })
        .expect("encode");
        assert!(GripperAction::Parallel.received_goal(&empty).is_err());
        for junk in [&[][..], &[0, 1, 0, 0][..], &[0, 1, 0, 0, 9, 9, 9][..]] {
            assert!(GripperAction::Parallel.outcome(junk).is_err());
            assert!(GripperAction::GripperCommand.received_goal(junk).is_err());
            assert!(accepted(junk).is_err());
        }
        let failed = GripperOutcome {
            status: goal_status::ABORTED,
            position: 0.2,
            stalled: false,
            reached_goal: false,
        };
        assert!(!failed.done());
    }
}
