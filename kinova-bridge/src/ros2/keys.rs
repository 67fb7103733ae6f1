//! rmw_zenoh's key expressions for topic data:
//! `<domain>/<fully qualified topic, no leading or trailing '/'>/<pkg>::msg::dds_::<Type>_/RIHS01_<type hash>`.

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
/// in ROS domain `domain`.
#[must_use]
pub fn topic_key(domain: u32, topic: &str, ty: &RosType) -> String {
    format!(
        "{domain}/{}/{}/RIHS01_{}",
        topic.trim_matches('/'),
        ty.dds_name(),
        ty.hash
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
            topic_key(0, "/chatter", &string),
            "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        let topic = qualified("/left/", "joint_trajectory_controller/joint_trajectory");
        assert_eq!(topic, "left/joint_trajectory_controller/joint_trajectory");
        assert_eq!(
            topic_key(0, &topic, &JOINT_TRAJECTORY),
            "0/left/joint_trajectory_controller/joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"
        );
        assert_eq!(qualified("", "/joint_states"), "joint_states");
    }
}
