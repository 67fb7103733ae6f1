//! The ROS graph as rmw_zenoh's liveliness tokens show it, and what the
//! bridge needs of it: the trajectory controller's subscription, the joint
//! states' publisher, the gripper's action server (of the action type the
//! bridge speaks) and the fault controller. Pure: token keys in, a report
//! out, naming what is missing and the likely cause (another domain, another
//! namespace, another gripper action type) instead of waiting silently.
//!
//! Token layout (ros2/rmw_zenoh `rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`):
//! `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>`
//! and, for entities, `/<topic>/<type>/<type hash>/<qos>`, '/' in names as '%'.

use serde::Serialize;

/// One entity of the graph, from its token.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entity {
    /// ROS domain.
    pub domain: u32,
    /// `NN`, `MP`, `MS`, `SS` or `SC`.
    pub kind: String,
    /// The node's namespace, `/` for the root.
    pub namespace: String,
    /// The node's name.
    pub node: String,
    /// Fully qualified topic or service name with its leading '/' (empty for
    /// a node).
    pub topic: String,
    /// The DDS-mangled type name (empty for a node).
    pub type_name: String,
}

fn unmangle(s: &str) -> String {
    s.replace('%', "/")
}

/// Parse one liveliness token key; `None` for anything that is not one.
#[must_use]
pub fn parse_token(key: &str) -> Option<Entity> {
    let parts: Vec<&str> = key.split('/').collect();
    if parts.len() < 9 || parts[0] != "@ros2_lv" {
        return None;
    }
    let domain = parts[1].parse().ok()?;
    let kind = parts[5].to_owned();
    let (topic, type_name) = if kind == "NN" {
        (String::new(), String::new())
    } else {
        (unmangle(parts.get(9)?), (*parts.get(10)?).to_owned())
    };
    Some(Entity {
        domain,
        kind,
        namespace: unmangle(parts[7]),
        node: parts[8].to_owned(),
        topic,
        type_name,
    })
}

/// What the bridge looks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Expected {
    /// ROS domain.
    pub domain: u32,
    /// The trajectory topic, fully qualified with its leading '/'.
    pub trajectory_topic: String,
    /// The joint states topic, likewise.
    pub joint_states_topic: String,
    /// The gripper action's `send_goal` service, likewise.
    pub send_goal_service: String,
    /// Its DDS type name for the action type the bridge speaks.
    pub send_goal_type: String,
    /// The other gripper action's `send_goal` type (a driver of another
    /// release serves that one).
    pub other_send_goal_type: String,
    /// The fault controller's `reset_fault` service.
    pub reset_fault_service: String,
}

/// What was found.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct GraphReport {
    /// The trajectory controller's subscription.
    pub trajectory_controller: bool,
    /// A joint states publisher.
    pub joint_states: bool,
    /// The gripper's action server of the expected type.
    pub gripper: bool,
    /// The fault controller's reset service (absent with fake hardware).
    pub fault_controller: bool,
    /// Nodes seen in the expected domain.
    pub nodes: usize,
    /// What is missing, each with its likely cause.
    pub problems: Vec<String>,
}

impl GraphReport {
    /// What the bridge cannot drive the arm without: the trajectory
    /// controller (the joint states are checked by their own staleness).
    #[must_use]
    pub fn blocking(&self) -> Option<String> {
        (!self.trajectory_controller).then(|| {
            self.problems
                .first()
                .cloned()
                .unwrap_or_else(|| "the trajectory controller".into())
        })
    }
}

fn tail(name: &str) -> &str {
    name.trim_start_matches('/')
}

/// Where else a topic or service of that name (below its namespace) is.
fn elsewhere(all: &[Entity], kind: &str, name: &str, expected: &Expected) -> Option<String> {
    let suffix = |topic: &str, ns_free: &str| topic.ends_with(&format!("/{ns_free}"));
    let base = [
        "joint_trajectory_controller/",
        "robotiq_gripper_controller/",
        "fault_controller/",
        "joint_states",
    ]
    .iter()
    .find_map(|b| tail(name).find(b).map(|i| &tail(name)[i..]))
    .unwrap_or(tail(name));
    let other: Vec<String> = all
        .iter()
        .filter(|e| e.kind == kind && suffix(&e.topic, base))
        .filter(|e| e.domain != expected.domain || e.topic != name)
        .map(|e| format!("{} in domain {}", e.topic, e.domain))
        .collect();
    (!other.is_empty()).then(|| other.join(", "))
}

/// The report for the tokens `keys` seen in every domain.
#[must_use]
pub fn report<S: AsRef<str>>(keys: &[S], expected: &Expected) -> GraphReport {
    let all: Vec<Entity> = keys
        .iter()
        .filter_map(|k| parse_token(k.as_ref()))
        .collect();
    let here: Vec<&Entity> = all.iter().filter(|e| e.domain == expected.domain).collect();
    let has = |kind: &str, topic: &str, ty: Option<&str>| {
        here.iter()
            .any(|e| e.kind == kind && e.topic == topic && ty.is_none_or(|t| e.type_name == t))
    };
    let mut out = GraphReport {
        trajectory_controller: has(
            "MS",
            &expected.trajectory_topic,
            Some("trajectory_msgs::msg::dds_::JointTrajectory_"),
        ),
        joint_states: has("MP", &expected.joint_states_topic, None),
        gripper: has(
            "SS",
            &expected.send_goal_service,
            Some(&expected.send_goal_type),
        ),
        fault_controller: has("SS", &expected.reset_fault_service, None),
        nodes: here.iter().filter(|e| e.kind == "NN").count(),
        problems: Vec::new(),
    };
    let domains = {
        let mut d: Vec<u32> = all.iter().map(|e| e.domain).collect();
        d.sort_unstable();
        d.dedup();
        d
    };
    let missing = |what: &str, kind: &str, name: &str| {
        let hint = elsewhere(&all, kind, name, expected).map_or_else(
            || {
                if out.nodes == 0 && !domains.is_empty() {
                    format!("; no ROS node in domain {}, nodes in domains {domains:?}: wrong --ros-domain?", expected.domain)
                } else if all.is_empty() {
                    "; no ROS 2 node at all: is the driver running with RMW_IMPLEMENTATION=rmw_zenoh_cpp and connected to this router?".into()
                } else {
                    String::new()
                }
            },
            |at| format!("; found {at}: wrong --ros-namespace or --ros-domain?"),
        );
        format!("{what} ({name} in domain {}){hint}", expected.domain)
    };
    if !out.trajectory_controller {
        out.problems.push(missing(
            "no subscription of the joint trajectory controller",
            "MS",
            &expected.trajectory_topic,
        ));
    }
    if !out.joint_states {
        out.problems.push(missing(
            "no joint states publisher",
            "MP",
            &expected.joint_states_topic,
        ));
    }
    if !out.gripper {
        if has(
            "SS",
            &expected.send_goal_service,
            Some(&expected.other_send_goal_type),
        ) {
            out.problems.push(format!(
                "the gripper's action server serves {}, not {}: set --gripper-action to the other type",
                expected.other_send_goal_type, expected.send_goal_type
            ));
        } else {
            out.problems.push(missing(
                "no gripper action server",
                "SS",
                &expected.send_goal_service,
            ));
        }
    }
    if !out.fault_controller {
        out.problems.push(format!(
            "no fault controller ({} in domain {}): faults cannot be read or reset (fake hardware has none)",
            expected.reset_fault_service, expected.domain
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expected(domain: u32) -> Expected {
        Expected {
            domain,
            trajectory_topic: "/joint_trajectory_controller/joint_trajectory".into(),
            joint_states_topic: "/joint_states".into(),
            send_goal_service: "/robotiq_gripper_controller/gripper_cmd/_action/send_goal".into(),
            send_goal_type: "control_msgs::action::dds_::ParallelGripperCommand_SendGoal_".into(),
            other_send_goal_type: "control_msgs::action::dds_::GripperCommand_SendGoal_".into(),
            reset_fault_service: "/fault_controller/reset_fault".into(),
        }
    }

    fn token(domain: u32, kind: &str, ns: &str, node: &str, topic: &str, ty: &str) -> String {
        let m = |s: &str| s.replace('/', "%");
        let head = format!("@ros2_lv/{domain}/8f2a1c/0/3/{kind}/%/{}/{node}", m(ns));
        if kind == "NN" {
            head
        } else {
            format!("{head}/{}/{ty}/RIHS01_00/::,:,:,:,,", m(topic))
        }
    }

    fn driver(domain: u32, ns: &str, gripper_type: &str) -> Vec<String> {
        let q = |t: &str| {
            if ns == "/" {
                t.to_owned()
            } else {
                format!("{ns}{t}")
            }
        };
        vec![
            token(domain, "NN", ns, "joint_trajectory_controller", "", ""),
            token(
                domain,
                "MS",
                ns,
                "joint_trajectory_controller",
                &q("/joint_trajectory_controller/joint_trajectory"),
                "trajectory_msgs::msg::dds_::JointTrajectory_",
            ),
            token(
                domain,
                "MP",
                ns,
                "joint_state_broadcaster",
                &q("/joint_states"),
                "sensor_msgs::msg::dds_::JointState_",
            ),
            token(
                domain,
                "SS",
                ns,
                "robotiq_gripper_controller",
                &q("/robotiq_gripper_controller/gripper_cmd/_action/send_goal"),
                gripper_type,
            ),
        ]
    }

    #[test]
    fn a_stock_driver_in_the_right_domain_is_found_and_what_is_missing_is_named() {
        let keys = driver(
            0,
            "/",
            "control_msgs::action::dds_::ParallelGripperCommand_SendGoal_",
        );
        let r = report(&keys, &expected(0));
        assert!(r.trajectory_controller && r.joint_states && r.gripper);
        assert!(!r.fault_controller);
        assert_eq!(r.blocking(), None);
        assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
        assert!(r.problems[0].contains("fake hardware"));
    }

    #[test]
    fn another_domain_namespace_or_gripper_type_is_said() {
        let parallel = "control_msgs::action::dds_::ParallelGripperCommand_SendGoal_";
        let r = report(&driver(1, "/", parallel), &expected(0));
        let why = r.blocking().expect("missing");
        assert!(why.contains("domain 1"), "{why}");
        let r = report(&driver(0, "/left", parallel), &expected(0));
        let why = r.blocking().expect("missing");
        assert!(
            why.contains("/left/joint_trajectory_controller/joint_trajectory"),
            "{why}"
        );
        assert!(why.contains("--ros-namespace"), "{why}");
        let r = report(
            &driver(
                0,
                "/",
                "control_msgs::action::dds_::GripperCommand_SendGoal_",
            ),
            &expected(0),
        );
        assert!(r.trajectory_controller && !r.gripper);
        assert!(
            r.problems[0].contains("--gripper-action"),
            "{:?}",
            r.problems
        );
        let none: [&str; 0] = [];
        let r = report(&none, &expected(0));
        assert!(r.blocking().expect("missing").contains("rmw_zenoh_cpp"));
        // Garbage keys are not tokens.
        assert_eq!(parse_token("@ros2_lv/x/y"), None);
        assert_eq!(parse_token("bgbg/alive/arm/left"), None);
        assert_eq!(parse_token("@ros2_lv/notanumber/a/0/0/NN/%/%/n"), None);
    }
}
