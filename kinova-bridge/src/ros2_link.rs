//! The bridge's link to one arm's ros2_kortex controllers, spoken directly in
//! rmw_zenoh's wire format (`ros2` module): a zenoh session to the ROS side's
//! router (`rmw_zenohd`), a one-point `JointTrajectory` stream to
//! `<namespace>/joint_trajectory_controller/joint_trajectory`, the arm's
//! `<namespace>/joint_states`, and liveliness tokens so `ros2 node list` and
//! `ros2 topic list` show the bridge. The gripper action is not spoken yet.

use std::time::Instant;

use anyhow::{Context, Result};
use sha2::{Digest, Sha256};
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use crate::gen3::{ArmModel, Joints, DOF};
use crate::joint_motion::JointState;
use crate::ros2::keys::{qualified, topic_key, JOINT_STATE, JOINT_TRAJECTORY};
use crate::ros2::liveliness::{entity_token, node_token, zid_text, EntityKind, NodeId, Qos};
use crate::ros2::msgs::{Duration, JointTrajectory, JointTrajectoryPoint};
use crate::ros2::{decode, encode, Attachment};

/// Where and as whom the bridge talks ROS 2.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ros2Options {
    /// The ROS side's zenoh router, e.g. `tcp/127.0.0.1:7447`.
    pub router: String,
    /// ROS domain id.
    pub domain: u32,
    /// The arm's namespace (ros2_kortex's launch `namespace`), e.g. `left`.
    pub namespace: String,
    /// Prefix of the joint names (ros2_kortex's launch `prefix`), e.g. `left_`.
    pub joint_prefix: String,
    /// The ROS node name the bridge announces.
    pub node_name: String,
}

/// What the link has seen, for status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Trajectories sent.
    pub sent: u64,
    /// Joint states decoded and used.
    pub joint_states: u64,
    /// Samples refused: no or bad attachment, bad CDR, wrong joints.
    pub refused: u64,
}

/// One arm's ROS 2 link.
pub struct Ros2Link {
    session: zenoh::Session,
    trajectory_key: String,
    states: Subscriber<FifoChannelHandler<Sample>>,
    _tokens: Vec<LivelinessToken>,
    names: [String; DOF],
    gid: [u8; 16],
    seq: i64,
    latest: Option<(Joints, Instant)>,
    /// Counts, for status.
    pub counters: LinkCounters,
}

/// The 16-byte GID of the bridge's publisher: stable for a given session,
/// node and topic, as rmw_zenoh derives its own from the liveliness key.
fn gid_of(token: &str) -> [u8; 16] {
    let digest = Sha256::digest(token.as_bytes());
    let mut gid = [0u8; 16];
    gid.copy_from_slice(&digest[..16]);
    gid
}

fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

impl Ros2Link {
    /// Connect to the ROS side and declare the stream, the subscription and
    /// the tokens.
    ///
    /// # Errors
    /// A zenoh failure.
    pub async fn open(options: &Ros2Options, model: &ArmModel) -> Result<Self> {
        let config = bus::BusConfig::member(&options.router)
            .to_zenoh()
            .map_err(anyhow::Error::msg)?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!("joining the ROS side at {}: {e}", options.router))?;
        let trajectory_topic = qualified(
            &options.namespace,
            "joint_trajectory_controller/joint_trajectory",
        );
        let states_topic = qualified(&options.namespace, "joint_states");
        let trajectory_key = topic_key(options.domain, &trajectory_topic, &JOINT_TRAJECTORY);
        let states_key = topic_key(options.domain, &states_topic, &JOINT_STATE);
        let states = session
            .declare_subscriber(states_key)
            .with(zenoh::handlers::FifoChannel::new(64))
            .await
            .map_err(|e| anyhow::anyhow!("subscribe joint_states: {e}"))?;
        let node = NodeId {
            domain: options.domain,
            zid: zid_text(&session.zid().to_le_bytes()),
            node: 0,
            enclave: "/".into(),
            namespace: format!("/{}", options.namespace.trim_matches('/')),
            name: options.node_name.clone(),
        };
        let publisher_token = entity_token(
            &node,
            1,
            EntityKind::Publisher,
            &format!("/{trajectory_topic}"),
            &JOINT_TRAJECTORY,
            &Qos::default(),
        );
        let subscription_token = entity_token(
            &node,
            2,
            EntityKind::Subscription,
            &format!("/{states_topic}"),
            &JOINT_STATE,
            &Qos::default(),
        );
        let mut tokens = Vec::new();
        for key in [
            node_token(&node),
            publisher_token.clone(),
            subscription_token,
        ] {
            tokens.push(
                session
                    .liveliness()
                    .declare_token(key)
                    .await
                    .map_err(|e| anyhow::anyhow!("liveliness token: {e}"))?,
            );
        }
        Ok(Self {
            session,
            trajectory_key,
            states,
            _tokens: tokens,
            names: model.joint_names(&options.joint_prefix),
            gid: gid_of(&publisher_token),
            seq: 0,
            latest: None,
            counters: LinkCounters::default(),
        })
    }

    /// Stream one point: where the arm should be `time_from_start` seconds
    /// from now, with its velocities.
    ///
    /// # Errors
    /// A non-finite joint or duration, or a zenoh failure.
    pub async fn send(&mut self, state: &JointState, time_from_start: f64) -> Result<()> {
        let tfs = Duration::from_secs(time_from_start).context("time_from_start")?;
        if !state.q.iter().chain(state.dq.iter()).all(|v| v.is_finite()) {
            anyhow::bail!("non-finite joints are never sent");
        }
        let msg = JointTrajectory {
            joint_names: self.names.to_vec(),
            points: vec![JointTrajectoryPoint {
                positions: state.q.iter().copied().collect(),
                velocities: state.dq.iter().copied().collect(),
                time_from_start: tfs,
                ..JointTrajectoryPoint::default()
            }],
            ..JointTrajectory::default()
        };
        let payload = encode(&msg)?;
        self.seq += 1;
        let attachment = Attachment {
            sequence: self.seq,
            stamp_ns: now_ns(),
            gid: self.gid,
        };
        self.session
            .put(&self.trajectory_key, payload)
            .attachment(attachment.to_bytes().to_vec())
            .await
            .map_err(|e| anyhow::anyhow!("publish trajectory: {e}"))?;
        self.counters.sent += 1;
        Ok(())
    }

    /// Drain the joint states received; the latest valid one, in the
    /// model's joint order, and when it arrived.
    pub fn poll(&mut self) -> Option<(Joints, Instant)> {
        while let Ok(Some(sample)) = self.states.try_recv() {
            match self.joints_of(&sample) {
                Some(q) => {
                    self.counters.joint_states += 1;
                    self.latest = Some((q, Instant::now()));
                }
                None => self.counters.refused += 1,
            }
        }
        self.latest
    }

    fn joints_of(&self, sample: &Sample) -> Option<Joints> {
        // rmw_zenoh subscribers drop samples without an attachment; so do we.
        Attachment::from_bytes(&sample.attachment()?.to_bytes()).ok()?;
        let msg: crate::ros2::JointState = decode(&sample.payload().to_bytes()).ok()?;
        if msg.position.len() != msg.name.len() {
            return None;
        }
        let mut q = Joints::zeros();
        for (i, name) in self.names.iter().enumerate() {
            let k = msg.name.iter().position(|n| n == name)?;
            let v = msg.position[k];
            if !v.is_finite() {
                return None;
            }
            q[i] = v;
        }
        Some(q)
    }
}
