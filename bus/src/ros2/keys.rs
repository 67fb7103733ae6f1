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

    const JOINT_STATE: RosType = RosType {
        name: "sensor_msgs/msg/JointState",
        hash: "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    };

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
        assert_eq!(
            qualified("/left/", "camera/image_raw/"),
            "left/camera/image_raw"
        );
        assert_eq!(qualified("", "/joint_states"), "joint_states");
        assert_eq!(
            action_part("/right", "gripper_cmd", "send_goal"),
            "right/gripper_cmd/_action/send_goal"
        );
        // Humble's rmw_zenoh: the same layout, no hash.
        assert_eq!(
            topic_key(3, "joint_states", &JOINT_STATE, Distro::Humble),
            "3/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported"
        );
    }
}
