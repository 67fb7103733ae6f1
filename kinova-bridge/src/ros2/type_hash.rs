//! The REP-2011 type hashes of the ROS 2 types the bridge exchanges with
//! ros2_kortex. The calculator is [`bus::ros2::type_hash`]'s (re-exported
//! here); this adds the types: joint state and trajectory, control_msgs'
//! two gripper actions and the fault controller's topic and service.

pub use bus::ros2::type_hash::*;

const DOUBLES: u8 = field_type::DOUBLE + field_type::UNBOUNDED_SEQUENCE;
const STRINGS: u8 = field_type::STRING + field_type::UNBOUNDED_SEQUENCE;
const JOINT_STATE: &str = "sensor_msgs/msg/JointState";

/// The types the bridge exchanges with ros2_kortex, on top of
/// [`Registry::builtin`]: joint state and trajectory, control_msgs' two
/// gripper actions, `example_interfaces`' `Bool` and `Trigger`.
#[must_use]
pub fn ros2_kortex() -> Registry {
    use field_type::{BOOLEAN, DOUBLE, STRING, UINT8};
    let mut r = Registry::builtin();
    r.message(
        JOINT_STATE,
        vec![
            Field::nested("header", HEADER),
            Field::plain("name", STRINGS),
            Field::plain("position", DOUBLES),
            Field::plain("velocity", DOUBLES),
            Field::plain("effort", DOUBLES),
        ],
    )
    .message(
        "trajectory_msgs/msg/JointTrajectoryPoint",
        vec![
            Field::plain("positions", DOUBLES),
            Field::plain("velocities", DOUBLES),
            Field::plain("accelerations", DOUBLES),
            Field::plain("effort", DOUBLES),
            Field::nested("time_from_start", "builtin_interfaces/msg/Duration"),
        ],
    )
    .message(
        "trajectory_msgs/msg/JointTrajectory",
        vec![
            Field::nested("header", HEADER),
            Field::plain("joint_names", STRINGS),
            Field::nested_seq("points", "trajectory_msgs/msg/JointTrajectoryPoint"),
        ],
    )
    .action(
        "control_msgs/action/ParallelGripperCommand",
        vec![Field::nested("command", JOINT_STATE)],
        vec![
            Field::nested("state", JOINT_STATE),
            Field::plain("stalled", BOOLEAN),
            Field::plain("reached_goal", BOOLEAN),
        ],
        vec![Field::nested("state", JOINT_STATE)],
    )
    .message(
        "control_msgs/msg/GripperCommand",
        vec![
            Field::plain("position", DOUBLE),
            Field::plain("max_effort", DOUBLE),
        ],
    );
    let state = || {
        vec![
            Field::plain("position", DOUBLE),
            Field::plain("effort", DOUBLE),
            Field::plain("stalled", BOOLEAN),
            Field::plain("reached_goal", BOOLEAN),
        ]
    };
    r.action(
        "control_msgs/action/GripperCommand",
        vec![Field::nested("command", "control_msgs/msg/GripperCommand")],
        state(),
        state(),
    );
    // The fault controller's topic and service. Trigger's request is
    // empty, so rosidl gives it its placeholder member (in the hash too).
    r.message(
        "example_interfaces/msg/Bool",
        vec![Field::plain("data", BOOLEAN)],
    )
    .service(
        "example_interfaces/srv/Trigger",
        vec![Field::plain("structure_needs_at_least_one_member", UINT8)],
        vec![
            Field::plain("success", BOOLEAN),
            Field::plain("message", STRING),
        ],
    );
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::keys;

    #[test]
    fn computed_hashes_match_the_ones_ros_2_publishes() {
        let r = ros2_kortex();
        for (ty, want) in [
            // Published RIHS01 hashes (ROS 2 Jazzy's generated type descriptions).
            (
                "sensor_msgs/msg/JointState",
                "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
            ),
            (
                "trajectory_msgs/msg/JointTrajectory",
                "179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
            ),
        ] {
            assert_eq!(r.type_hash(ty).expect("described"), want, "{ty}");
        }
    }

    #[test]
    fn the_key_constants_are_what_the_calculator_computes() {
        let r = ros2_kortex();
        for ty in keys::ALL {
            assert_eq!(
                r.type_hash(ty.name).expect("described"),
                ty.hash,
                "{}",
                ty.name
            );
        }
    }
}
