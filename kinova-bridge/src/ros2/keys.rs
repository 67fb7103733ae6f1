//! rmw_zenoh's key expressions for topic data and services:
//! `<domain>/<fully qualified name, no leading or trailing '/'>/<pkg>::<kind>::dds_::<Type>_/RIHS01_<type hash>`.
//! A service's type and hash are the service's own (what rmw_zenoh gets by
//! dropping `Response_` from the response type's name, and from the service
//! type support's hash), not its request's.

/// A ROS 2 message type as rmw_zenoh names it on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    /// `pkg/msg/Name`.
    pub name: &'static str,
    /// REP-2011 type hash (RIHS01), 64 hex digits.
    pub hash: &'static str,
}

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

/// How keys and tokens write a type's hash: rmw_zenoh on Jazzy (0.2.4 and
/// later), Kilted and Rolling write `RIHS01_<hash>`; Humble's rmw_zenoh
/// (0.1.2 and later) writes the literal `TypeHashNotSupported` and is
/// otherwise laid out the same (ros2/rmw_zenoh `liveliness_utils.cpp`, its
/// humble branch and CHANGELOG.rst).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Distro {
    /// Jazzy, Kilted, Rolling: RIHS01 type hashes.
    #[default]
    Jazzy,
    /// Humble: no type hashes.
    Humble,
}

impl Distro {
    /// The hash segment of a key or token for `ty`.
    #[must_use]
    pub fn hash_segment(self, ty: &RosType) -> String {
        match self {
            Self::Jazzy => format!("RIHS01_{}", ty.hash),
            Self::Humble => "TypeHashNotSupported".to_owned(),
        }
    }
}

impl RosType {
    /// `pkg::msg::dds_::Name_`, the DDS-mangled name in keys and tokens.
    #[must_use]
    pub fn dds_name(&self) -> String {
        let mut parts = self.name.splitn(3, '/');
        let (pkg, kind, ty) = (
            parts.next().unwrap_or_default(),
            parts.next().unwrap_or_default(),
            parts.next().unwrap_or_default(),
        );
        format!("{pkg}::{kind}::dds_::{ty}_")
    }
}

/// The fully qualified name of `topic` in `namespace` (either may have
/// leading or trailing slashes), without leading or trailing '/'.
#[must_use]
pub fn qualified(namespace: &str, topic: &str) -> String {
    let ns = namespace.trim_matches('/');
    let topic = topic.trim_matches('/');
    if ns.is_empty() {
        topic.to_owned()
    } else {
        format!("{ns}/{topic}")
    }
}

/// The data key of `topic` (fully qualified, see [`qualified`]) carrying `ty`
/// in ROS domain `domain`, its hash written as `distro`'s rmw_zenoh does.
#[must_use]
pub fn topic_key(domain: u32, topic: &str, ty: &RosType, distro: Distro) -> String {
    format!(
        "{domain}/{}/{}/{}",
        topic.trim_matches('/'),
        ty.dds_name(),
        distro.hash_segment(ty)
    )
}

/// The key of the service `service` (fully qualified) of type `ty`: laid
/// out as a topic's (rmw_zenoh's `TopicInfo` serves both).
#[must_use]
pub fn service_key(domain: u32, service: &str, ty: &RosType, distro: Distro) -> String {
    topic_key(domain, service, ty, distro)
}

/// The fully qualified name of one of an action's services or topics
/// (`send_goal`, `get_result`, `cancel_goal`, `feedback`, `status`).
#[must_use]
pub fn action_part(namespace: &str, action: &str, part: &str) -> String {
    qualified(
        namespace,
        &format!("{}/_action/{part}", action.trim_matches('/')),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_laid_out_as_rmw_zenoh_does() {
        // The design document's example, with std_msgs/String.
        let string = RosType {
            name: "std_msgs/msg/String",
            hash: "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        };
        assert_eq!(
            topic_key(0, "/chatter", &string, Distro::Jazzy),
            "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        let topic = qualified("/left/", "joint_trajectory_controller/joint_trajectory");
        assert_eq!(topic, "left/joint_trajectory_controller/joint_trajectory");
        assert_eq!(
            topic_key(0, &topic, &JOINT_TRAJECTORY, Distro::Jazzy),
            "0/left/joint_trajectory_controller/joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"
        );
        assert_eq!(qualified("", "/joint_states"), "joint_states");
        assert_eq!(
            service_key(
                0,
                &action_part("/right", "robotiq_gripper_controller/gripper_cmd", "send_goal"),
                &PARALLEL_GRIPPER_SEND_GOAL,
                Distro::Jazzy
            ),
            "0/right/robotiq_gripper_controller/gripper_cmd/_action/send_goal/control_msgs::action::dds_::ParallelGripperCommand_SendGoal_/RIHS01_567c37373fed1260adbe047415688c73e4f3e94b2e3982761ecc71fd63d710a7"
        );
        // Humble's rmw_zenoh: the same layout, no hash.
        assert_eq!(
            topic_key(3, "joint_states", &JOINT_STATE, Distro::Humble),
            "3/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported"
        );
    }
}
