//! rmw_zenoh's liveliness tokens: what makes a process appear in
//! `ros2 node list` and `ros2 topic list` on the robot side (data flows by
//! key alone). Layout, from rmw_zenoh's `liveliness_utils.cpp`:
//!
//! `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>`
//! then, for publishers, subscriptions, services and clients,
//! `/<topic>/<type>/<type hash>/<qos>`; every '/' inside a name becomes '%'
//! (the root namespace and the default enclave `/` are `%`), and a QoS field
//! equal to rmw_zenoh's default (reliable, volatile, keep-last, depth 42,
//! no deadline, lifespan or lease) is left empty.

use super::keys::{Distro, RosType};

/// What a token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    /// A node (`NN`).
    Node,
    /// A publisher (`MP`).
    Publisher,
    /// A subscription (`MS`).
    Subscription,
    /// A service server (`SS`).
    Service,
    /// A service client (`SC`).
    Client,
}

impl EntityKind {
    fn code(self) -> &'static str {
        match self {
            Self::Node => "NN",
            Self::Publisher => "MP",
            Self::Subscription => "MS",
            Self::Service => "SS",
            Self::Client => "SC",
        }
    }
}

/// The QoS an entity announces, as far as the token carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Best effort instead of reliable.
    pub best_effort: bool,
    /// Transient local instead of volatile.
    pub transient_local: bool,
    /// History depth (keep-last); rmw_zenoh's default is 42.
    pub depth: usize,
}

impl Default for Qos {
    fn default() -> Self {
        Self {
            best_effort: false,
            transient_local: false,
            depth: 42,
        }
    }
}

impl Qos {
    /// `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>`
    /// with the defaults left empty (enum values of `rmw/types.h`: best
    /// effort 2, transient local 1).
    #[must_use]
    pub fn token_text(&self) -> String {
        let reliability = if self.best_effort { "2" } else { "" };
        let durability = if self.transient_local { "1" } else { "" };
        let depth = if self.depth == 42 {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!("{reliability}:{durability}:,{depth}:,:,:,,")
    }
}

/// A node as rmw_zenoh identifies it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeId {
    /// ROS domain.
    pub domain: u32,
    /// The zenoh session id as zenoh prints it (`session.zid().to_string()`),
    /// which is what rmw_zenoh writes (`liveliness_utils.cpp`: `zid.to_string()`).
    pub zid: String,
    /// The node's number within its session.
    pub node: u64,
    /// Enclave (`/` by default).
    pub enclave: String,
    /// Namespace (`/` for the root).
    pub namespace: String,
    /// Node name.
    pub name: String,
}

/// '/' becomes '%'.
#[must_use]
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

fn prefix(node: &NodeId, entity: u64, kind: EntityKind) -> String {
    format!(
        "@ros2_lv/{}/{}/{}/{}/{}/{}/{}/{}",
        node.domain,
        node.zid,
        node.node,
        entity,
        kind.code(),
        mangle(&node.enclave),
        mangle(&node.namespace),
        mangle(&node.name)
    )
}

/// The node's own token (its entity id is its node id).
#[must_use]
pub fn node_token(node: &NodeId) -> String {
    prefix(node, node.node, EntityKind::Node)
}

/// The token of a publisher, subscription, service or client `entity` of
/// `node` on `topic` (fully qualified, with its leading '/').
#[must_use]
pub fn entity_token(
    node: &NodeId,
    entity: u64,
    kind: EntityKind,
    topic: &str,
    ty: &RosType,
    qos: &Qos,
    distro: Distro,
) -> String {
    format!(
        "{}/{}/{}/{}/{}",
        prefix(node, entity, kind),
        mangle(topic),
        ty.dds_name(),
        distro.hash_segment(ty),
        qos.token_text()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const JOINT_TRAJECTORY: RosType = RosType {
        name: "trajectory_msgs/msg/JointTrajectory",
        hash: "179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
    };

    fn node() -> NodeId {
        NodeId {
            domain: 0,
            zid: "a1234".into(),
            node: 0,
            enclave: "/".into(),
            namespace: "/left".into(),
            name: "bgbg_bridge".into(),
        }
    }

    #[test]
    fn tokens_are_laid_out_as_rmw_zenoh_does() {
        assert_eq!(
            node_token(&node()),
            "@ros2_lv/0/a1234/0/0/NN/%/%left/bgbg_bridge"
        );
        assert_eq!(
            entity_token(
                &node(),
                3,
                EntityKind::Publisher,
                "/left/joint_trajectory_controller/joint_trajectory",
                &JOINT_TRAJECTORY,
                &Qos::default(),
                Distro::Jazzy,
            ),
            "@ros2_lv/0/a1234/0/3/MP/%/%left/bgbg_bridge/%left%joint_trajectory_controller%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e/::,:,:,:,,"
        );
        let custom = Qos {
            best_effort: true,
            transient_local: true,
            depth: 10,
        };
        assert_eq!(custom.token_text(), "2:1:,10:,:,:,,");
    }
}
