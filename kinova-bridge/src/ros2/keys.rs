//! rmw_zenoh's keys of the ROS 2 types the bridge exchanges with
//! ros2_kortex; the key rules themselves are [`bus::ros2::keys`]'s,
//! re-exported here.

pub use bus::ros2::keys::*;

/// `trajectory_msgs/msg/JointTrajectory`; the hash is what
/// [`super::type_hash`] computes from the message definition (tested).
pub const JOINT_TRAJECTORY: RosType = RosType {
    name: "trajectory_msgs/msg/JointTrajectory",
    hash: "179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
};

/// `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: RosType = RosType {
    name: "sensor_msgs/msg/JointState",
    hash: "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
};

/// `control_msgs/action/ParallelGripperCommand`'s `send_goal` service.
pub const PARALLEL_GRIPPER_SEND_GOAL: RosType = RosType {
    name: "control_msgs/action/ParallelGripperCommand_SendGoal",
    hash: "567c37373fed1260adbe047415688c73e4f3e94b2e3982761ecc71fd63d710a7",
};

/// `control_msgs/action/ParallelGripperCommand`'s `get_result` service.
pub const PARALLEL_GRIPPER_GET_RESULT: RosType = RosType {
    name: "control_msgs/action/ParallelGripperCommand_GetResult",
    hash: "e4c7f0e8a831ce5625ed20abcd13796406d945f92ebc7ad5972e0b0d29b381bd",
};

/// `control_msgs/action/GripperCommand`'s `send_goal` service.
pub const GRIPPER_COMMAND_SEND_GOAL: RosType = RosType {
    name: "control_msgs/action/GripperCommand_SendGoal",
    hash: "6bf8cc4ce80cd499e7dd3258c03c50c3fa6672b469ff8355339ef1df77fcd212",
};

/// `control_msgs/action/GripperCommand`'s `get_result` service.
pub const GRIPPER_COMMAND_GET_RESULT: RosType = RosType {
    name: "control_msgs/action/GripperCommand_GetResult",
    hash: "7e60a7606063d4a2728d21badac099e68b734a196ac3ab42d1d4c668eb0bb3cd",
};

/// `example_interfaces/msg/Bool`: the fault controller's `internal_fault`.
pub const BOOL: RosType = RosType {
    name: "example_interfaces/msg/Bool",
    hash: "4765c142500f8fd4e1a32fb3edd7b7d9d822a16ec270445f5120e772c5f9aed5",
};

/// `example_interfaces/srv/Trigger`: the fault controller's `reset_fault`.
pub const TRIGGER: RosType = RosType {
    name: "example_interfaces/srv/Trigger",
    hash: "cfeeee47f8105dd7685e4c92d46d4074669cb1c477402be1dea37486542a69e0",
};

/// Every type in this module, for the test against [`super::type_hash`].
pub const ALL: &[RosType] = &[
    JOINT_TRAJECTORY,
    JOINT_STATE,
    PARALLEL_GRIPPER_SEND_GOAL,
    PARALLEL_GRIPPER_GET_RESULT,
    GRIPPER_COMMAND_SEND_GOAL,
    GRIPPER_COMMAND_GET_RESULT,
    BOOL,
    TRIGGER,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bridge_s_keys_are_laid_out_as_rmw_zenoh_does() {
        let topic = qualified("/left/", "joint_trajectory_controller/joint_trajectory");
        assert_eq!(topic, "left/joint_trajectory_controller/joint_trajectory");
        assert_eq!(
            topic_key(0, &topic, &JOINT_TRAJECTORY, Distro::Jazzy),
            "0/left/joint_trajectory_controller/joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"
        );
        assert_eq!(
            service_key(
                0,
                &action_part("/right", "robotiq_gripper_controller/gripper_cmd", "send_goal"),
                &PARALLEL_GRIPPER_SEND_GOAL,
                Distro::Jazzy
            ),
            "0/right/robotiq_gripper_controller/gripper_cmd/_action/send_goal/control_msgs::action::dds_::ParallelGripperCommand_SendGoal_/RIHS01_567c37373fed1260adbe047415688c73e4f3e94b2e3982761ecc71fd63d710a7"
        );
        assert_eq!(
            topic_key(3, "joint_states", &JOINT_STATE, Distro::Humble),
            "3/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported"
        );
    }
}
