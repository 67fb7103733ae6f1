//! The bridge's link to one arm's ros2_kortex controllers, spoken directly in
//! rmw_zenoh's wire format (`ros2` module): a zenoh session to the ROS side's
//! router (`rmw_zenohd`); the controller's trajectory topic
//! `<namespace>/joint_trajectory_controller/joint_trajectory`, streamed with
//! windows that end at rest ([`crate::ros2::stream`]) and checked against the
//! controller's rules before they leave; the latest `<namespace>/joint_states`
//! (read wrapped, made continuous); the gripper's action
//! `<namespace>/robotiq_gripper_controller/gripper_cmd` ([`GripperLink`]); the
//! fault controller's `internal_fault` and `reset_fault`; what the ROS graph
//! holds of all that ([`crate::ros2::graph`]); and liveliness tokens so
//! `ros2 node list`, `ros2 topic list` and `ros2 service list` show the
//! bridge.

use std::time::{Duration as WallDuration, Instant};

use anyhow::Result;
use sha2::{Digest, Sha256};
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use crate::gen3::{ArmModel, Joints, DOF};
use crate::joint_motion::JointState;
use crate::ros2::graph::{self, GraphReport};
use crate::ros2::gripper::{self, GripperAction, GripperOutcome};
use crate::ros2::keys::{
    action_part, qualified, service_key, topic_key, Distro, RosType, BOOL, JOINT_STATE,
    JOINT_TRAJECTORY, TRIGGER,
};
use crate::ros2::liveliness::{entity_token, node_token, EntityKind, NodeId, Qos};
use crate::ros2::msgs::{Bool, JointTrajectory, TriggerRequest, TriggerResponse};
use crate::ros2::stream::{self, Rejected};
use crate::ros2::{decode, encode, Attachment};

/// Where and as whom the bridge talks ROS 2.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ros2Options {
    /// The ROS side's zenoh router, e.g. `tcp/127.0.0.1:7447`.
    pub router: String,
    /// ROS domain id (`ROS_DOMAIN_ID` of the arm's driver).
    pub domain: u32,
    /// The arm's namespace: empty (`/`) for ros2_kortex's stock launch.
    pub namespace: String,
    /// Prefix of the joint names: empty for the stock launch.
    pub joint_prefix: String,
    /// The ROS node name the bridge announces.
    pub node_name: String,
    /// Which action the gripper controller serves.
    pub gripper_action: GripperAction,
    /// How long a gripper goal may take, from sending it to its result.
    pub gripper_timeout: WallDuration,
    /// How keys write type hashes.
    pub distro: Distro,
}

/// Why the link did not send a trajectory.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkError {
    /// No trajectory can be made from the state (a non-finite one).
    #[error("{what}: {why}")]
    NoTrajectory {
        /// Which trajectory: `window` or `stop`.
        what: &'static str,
        /// Why.
        why: Rejected,
    },
    /// The bridge's own check found a rule of the controller's broken (a
    /// bug if it ever happens): not sent.
    #[error("not sent: the controller would refuse it: {0}")]
    NotSent(Rejected),
    /// The message does not encode.
    #[error(transparent)]
    Encode(#[from] crate::ros2::CdrError),
    /// Zenoh failed to publish it.
    #[error("publish trajectory: {0}")]
    Publish(String),
}

/// What the link has seen, for status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkCounters {
    /// Trajectories sent (windows and stops).
    pub sent: u64,
    /// Stops sent (holds).
    pub stops: u64,
    /// Trajectories the bridge did not send because they broke one of the
    /// controller's rules (never expected: a bug if counted).
    pub not_sent: u64,
    /// Joint states decoded and used.
    pub joint_states: u64,
    /// Samples refused: no or bad attachment, bad CDR, wrong joints.
    pub refused: u64,
}

/// One arm's ROS 2 link.
pub struct Ros2Link {
    session: zenoh::Session,
    trajectory_key: String,
    states: Subscriber<RingChannelHandler<Sample>>,
    faults: Subscriber<RingChannelHandler<Sample>>,
    _tokens: Vec<LivelinessToken>,
    names: [String; DOF],
    gid: [u8; 16],
    seq: i64,
    latest: Option<(JointState, Instant)>,
    fault: Option<bool>,
    reset: ServiceClient,
    graph: tokio::sync::watch::Receiver<Option<GraphReport>>,
    /// The last trajectory refused by the bridge's own check, and why.
    pub last_not_sent: Option<String>,
    /// Counts, for status.
    pub counters: LinkCounters,
    /// The gripper's action client.
    pub gripper: GripperLink,
}

/// The 16-byte GID of one of the bridge's entities: stable for a given
/// session, node and topic, as rmw_zenoh derives its own from the
/// liveliness key.
fn gid_of(token: &str) -> [u8; 16] {
    let digest = Sha256::digest(token.as_bytes());
    let mut gid = [0u8; 16];
    gid.copy_from_slice(&digest[..16]);
    gid
}

/// How often the ROS graph is looked at, until everything is found and
/// after.
const GRAPH_EVERY: [WallDuration; 2] = [WallDuration::from_secs(1), WallDuration::from_secs(5)];

impl Ros2Link {
    /// Connect to the ROS side and declare the stream, the subscriptions,
    /// the service clients and the tokens; start watching the ROS graph.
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
        let d = options.distro;
        let trajectory_topic = qualified(
            &options.namespace,
            "joint_trajectory_controller/joint_trajectory",
        );
        let states_topic = qualified(&options.namespace, "joint_states");
        let fault_topic = qualified(&options.namespace, "fault_controller/internal_fault");
        let reset_service = qualified(&options.namespace, "fault_controller/reset_fault");
        let trajectory_key = topic_key(options.domain, &trajectory_topic, &JOINT_TRAJECTORY, d);
        // Only the latest sample of each: the joint states come at 1 kHz.
        let states = session
            .declare_subscriber(topic_key(options.domain, &states_topic, &JOINT_STATE, d))
            .with(RingChannel::new(1))
            .await
            .map_err(|e| anyhow::anyhow!("subscribe joint_states: {e}"))?;
        let faults = session
            .declare_subscriber(topic_key(options.domain, &fault_topic, &BOOL, d))
            .with(RingChannel::new(1))
            .await
            .map_err(|e| anyhow::anyhow!("subscribe internal_fault: {e}"))?;
        let node = NodeId {
            domain: options.domain,
            zid: session.zid().to_string(),
            node: 0,
            enclave: "/".into(),
            namespace: format!("/{}", options.namespace.trim_matches('/')),
            name: options.node_name.clone(),
        };
        let token = |entity, kind, topic: &str, ty: &RosType| {
            entity_token(
                &node,
                entity,
                kind,
                &format!("/{topic}"),
                ty,
                &Qos::default(),
                d,
            )
        };
        let publisher_token = token(
            1,
            EntityKind::Publisher,
            &trajectory_topic,
            &JOINT_TRAJECTORY,
        );
        let gripper = GripperLink::new(&session, options, &node);
        let reset = ServiceClient::new(options, &node, 7, &reset_service, &TRIGGER);
        let mut tokens = Vec::new();
        for key in [
            node_token(&node),
            publisher_token.clone(),
            token(2, EntityKind::Subscription, &states_topic, &JOINT_STATE),
            gripper.send_goal.token.clone(),
            gripper.get_result.token.clone(),
            token(6, EntityKind::Subscription, &fault_topic, &BOOL),
            reset.token.clone(),
        ] {
            tokens.push(
                session
                    .liveliness()
                    .declare_token(key)
                    .await
                    .map_err(|e| anyhow::anyhow!("liveliness token: {e}"))?,
            );
        }
        let expected = graph::Expected {
            domain: options.domain,
            trajectory_topic: format!("/{trajectory_topic}"),
            joint_states_topic: format!("/{states_topic}"),
            send_goal_service: format!(
                "/{}",
                action_part(&options.namespace, gripper::ACTION, "send_goal")
            ),
            send_goal_type: options.gripper_action.send_goal_type().dds_name(),
            other_send_goal_type: match options.gripper_action {
                GripperAction::Parallel => GripperAction::GripperCommand,
                GripperAction::GripperCommand => GripperAction::Parallel,
            }
            .send_goal_type()
            .dds_name(),
            reset_fault_service: format!("/{reset_service}"),
        };
        let (tx, graph) = tokio::sync::watch::channel(None);
        tokio::spawn(watch_graph(session.clone(), expected, tx));
        Ok(Self {
            session,
            trajectory_key,
            states,
            faults,
            _tokens: tokens,
            names: model.joint_names(&options.joint_prefix),
            gid: gid_of(&publisher_token),
            seq: 0,
            latest: None,
            fault: None,
            reset,
            graph,
            last_not_sent: None,
            counters: LinkCounters::default(),
            gripper,
        })
    }

    /// Send `msg`; a `stop` waits out a congested link rather than being
    /// dropped (a window that is dropped is replaced 10 ms later; a stop is
    /// sent once a second). Synchronous: zenoh resolves a put at once (its
    /// future is `ready(wait())`).
    fn put(&mut self, msg: &JointTrajectory, stop: bool) -> Result<(), LinkError> {
        use zenoh::Wait;
        if let Err(why) = stream::check(msg, &self.names) {
            self.counters.not_sent += 1;
            self.last_not_sent = Some(why.to_string());
            return Err(LinkError::NotSent(why));
        }
        let payload = encode(msg)?;
        self.seq += 1;
        let attachment = Attachment::now(self.seq, self.gid);
        let congestion = if stop {
            zenoh::qos::CongestionControl::Block
        } else {
            zenoh::qos::CongestionControl::Drop
        };
        self.session
            .put(&self.trajectory_key, payload)
            .attachment(attachment.to_bytes().to_vec())
            .congestion_control(congestion)
            .wait()
            .map_err(|e| LinkError::Publish(e.to_string()))?;
        self.counters.sent += 1;
        Ok(())
    }

    /// Stream one window: the arm at `next` `lead` seconds from now, then at
    /// rest where braking from there ends ([`stream::window`]).
    ///
    /// # Errors
    /// [`LinkError`]: a non-finite state, a window the controller would
    /// refuse (not sent), or a zenoh failure.
    pub fn send(
        &mut self,
        model: &ArmModel,
        next: &JointState,
        lead: f64,
    ) -> Result<(), LinkError> {
        let msg =
            stream::window(model, &self.names, next, lead).ok_or(LinkError::NoTrajectory {
                what: "window",
                why: Rejected::NonFinite(0),
            })?;
        self.put(&msg, false)
    }

    /// Stop the arm: to rest where braking from its measured state ends, in
    /// no less than `min_s` ([`stream::stop`]).
    ///
    /// # Errors
    /// As [`Self::send`].
    pub fn stop(
        &mut self,
        model: &ArmModel,
        measured: &JointState,
        min_s: f64,
    ) -> Result<(), LinkError> {
        let msg =
            stream::stop(model, &self.names, measured, min_s).ok_or(LinkError::NoTrajectory {
                what: "stop",
                why: Rejected::NonFinite(0),
            })?;
        self.put(&msg, true)?;
        self.counters.stops += 1;
        Ok(())
    }

    /// The latest valid joint state received, in the model's joint order,
    /// continuous joints unwrapped against the previous one (or against
    /// `reference`, the bridge's own idea of the joints, for the first), and
    /// when it arrived.
    pub fn poll(&mut self, model: &ArmModel, reference: &Joints) -> Option<(JointState, Instant)> {
        if let Ok(Some(sample)) = self.states.try_recv() {
            let near = self.latest.map_or(*reference, |(s, _)| s.q);
            match self.joints_of(&sample) {
                Some(mut state) => {
                    state.q = model.unwrap_near(&state.q, &near);
                    self.counters.joint_states += 1;
                    self.latest = Some((state, Instant::now()));
                }
                None => self.counters.refused += 1,
            }
        }
        self.latest
    }

    fn joints_of(&self, sample: &Sample) -> Option<JointState> {
        // rmw_zenoh subscribers drop samples without an attachment; so do we.
        Attachment::from_bytes(&sample.attachment()?.to_bytes()).ok()?;
        let msg: crate::ros2::JointState = decode(&sample.payload().to_bytes()).ok()?;
        if msg.position.len() != msg.name.len()
            || !(msg.velocity.is_empty() || msg.velocity.len() == msg.name.len())
        {
            return None;
        }
        let mut state = JointState::at_rest(Joints::zeros());
        for (i, name) in self.names.iter().enumerate() {
            let k = msg.name.iter().position(|n| n == name)?;
            let (q, dq) = (msg.position[k], msg.velocity.get(k).copied().unwrap_or(0.0));
            if !(q.is_finite() && dq.is_finite()) {
                return None;
            }
            state.q[i] = q;
            state.dq[i] = dq;
        }
        Some(state)
    }

    /// The fault controller's `internal_fault` as last published; `None`
    /// before any (fake hardware has no fault controller).
    pub fn fault(&mut self) -> Option<bool> {
        if let Ok(Some(sample)) = self.faults.try_recv() {
            let attached = sample
                .attachment()
                .is_some_and(|a| Attachment::from_bytes(&a.to_bytes()).is_ok());
            match decode::<Bool>(&sample.payload().to_bytes()) {
                Ok(b) if attached => self.fault = Some(b.data),
                _ => self.counters.refused += 1,
            }
        }
        self.fault
    }

    /// Call the fault controller's `reset_fault` (an operator's act:
    /// `bgbg fault-reset`); the answer comes on the receiver.
    pub fn reset_fault(
        &mut self,
        timeout: WallDuration,
    ) -> tokio::sync::oneshot::Receiver<Result<TriggerResponse, GoalError>> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let (key, attachment) = self.reset.next();
        let session = self.session.clone();
        tokio::spawn(async move {
            let outcome = match encode(&TriggerRequest::default()) {
                Ok(request) => call(&session, &key, &attachment, request, timeout)
                    .await
                    .and_then(|bytes| {
                        decode::<TriggerResponse>(&bytes).map_err(|e| GoalError::Bad {
                            service: "reset_fault".into(),
                            why: e.to_string(),
                        })
                    }),
                Err(e) => Err(GoalError::Bad {
                    service: "reset_fault".into(),
                    why: e.to_string(),
                }),
            };
            let _ = tx.send(outcome);
        });
        rx
    }

    /// What the ROS graph held at the last look; `None` before the first.
    #[must_use]
    pub fn graph(&self) -> Option<GraphReport> {
        self.graph.borrow().clone()
    }
}

/// Look at the ROS graph now and then until the link is dropped.
async fn watch_graph(
    session: zenoh::Session,
    expected: graph::Expected,
    tx: tokio::sync::watch::Sender<Option<GraphReport>>,
) {
    let mut said: Vec<String> = Vec::new();
    while !tx.is_closed() {
        let mut keys = Vec::new();
        if let Ok(replies) = session
            .liveliness()
            .get("@ros2_lv/**")
            .timeout(WallDuration::from_millis(800))
            .await
        {
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    keys.push(sample.key_expr().as_str().to_owned());
                }
            }
        }
        let report = graph::report(&keys, &expected);
        if report.problems != said {
            for p in &report.problems {
                tracing::warn!("ROS graph: {p}");
            }
            said.clone_from(&report.problems);
        }
        let complete = report.problems.is_empty();
        if tx.send(Some(report)).is_err() {
            return;
        }
        tokio::time::sleep(GRAPH_EVERY[usize::from(complete)]).await;
    }
}

/// One service client: its key, its liveliness token, the GID its requests
/// carry and its sequence numbers.
#[derive(Debug, Clone)]
struct ServiceClient {
    key: String,
    token: String,
    gid: [u8; 16],
    seq: i64,
}

impl ServiceClient {
    fn new(options: &Ros2Options, node: &NodeId, entity: u64, name: &str, ty: &RosType) -> Self {
        let token = entity_token(
            node,
            entity,
            EntityKind::Client,
            &format!("/{name}"),
            ty,
            &Qos::default(),
            options.distro,
        );
        Self {
            key: service_key(options.domain, name, ty, options.distro),
            gid: gid_of(&token),
            token,
            seq: 0,
        }
    }

    /// The next request's key, attachment and sequence number.
    fn next(&mut self) -> (String, Attachment) {
        self.seq += 1;
        (self.key.clone(), Attachment::now(self.seq, self.gid))
    }
}

/// Why a gripper goal did not end in a result.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GoalError {
    /// The server answered `accepted = false`.
    #[error("the gripper controller refused the goal")]
    Refused,
    /// No answer in time: no server, or it went away.
    #[error("no answer from {0} in time")]
    NoAnswer(String),
    /// An answer that is not rmw_zenoh's or not the action's.
    #[error("bad answer from {service}: {why}")]
    Bad {
        /// Which service answered.
        service: String,
        /// What was wrong.
        why: String,
    },
}

/// What the gripper link has done, for status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct GripperCounters {
    /// Goals sent.
    pub goals: u64,
    /// Goals that ended with the gripper where it was asked to be (or
    /// stalled on a part).
    pub done: u64,
    /// Goals the controller refused.
    pub refused: u64,
    /// Goals that failed: aborted, no answer, or a bad one.
    pub failed: u64,
}

type GoalOutcome = Result<GripperOutcome, GoalError>;

/// The gripper through its action: a goal whenever the commanded state
/// changes (a newer goal supersedes one in flight, as the controller
/// preempts), and the state the gripper *reports* — closed only once a
/// close goal has ended with the gripper closed or stalled on a part, open
/// once an open goal has ended — rather than the state commanded. A refused,
/// failed or unanswered goal is counted, said in [`Self::last_error`], and
/// sent again after [`Self::retry_after`].
pub struct GripperLink {
    session: zenoh::Session,
    action: GripperAction,
    joint: String,
    send_goal: ServiceClient,
    get_result: ServiceClient,
    timeout: WallDuration,
    goals_made: u64,
    asked: Option<bool>,
    pending: Option<tokio::sync::oneshot::Receiver<GoalOutcome>>,
    retry_at: Option<Instant>,
    reported: Option<bool>,
    /// Wait this long after a goal went wrong before sending it again.
    pub retry_after: WallDuration,
    /// Counts, for status.
    pub counters: GripperCounters,
    /// The last goal that went wrong, and why.
    pub last_error: Option<String>,
}

impl GripperLink {
    fn new(session: &zenoh::Session, options: &Ros2Options, node: &NodeId) -> Self {
        let action = options.gripper_action;
        Self {
            session: session.clone(),
            action,
            joint: format!("{}{}", options.joint_prefix, gripper::GRIPPER_JOINT),
            send_goal: ServiceClient::new(
                options,
                node,
                3,
                &action_part(&options.namespace, gripper::ACTION, "send_goal"),
                &action.send_goal_type(),
            ),
            get_result: ServiceClient::new(
                options,
                node,
                4,
                &action_part(&options.namespace, gripper::ACTION, "get_result"),
                &action.get_result_type(),
            ),
            timeout: options.gripper_timeout,
            goals_made: 0,
            asked: None,
            pending: None,
            retry_at: None,
            reported: None,
            retry_after: WallDuration::from_secs(1),
            counters: GripperCounters::default(),
            last_error: None,
        }
    }

    /// Whether the gripper reports itself closed; `None` before any goal
    /// ended.
    #[must_use]
    pub fn reported_closed(&self) -> Option<bool> {
        self.reported
    }

    /// Whether a goal is in flight.
    #[must_use]
    pub fn busy(&self) -> bool {
        self.pending.is_some()
    }

    /// One control cycle: take in a goal's end if it came, and send a goal
    /// if the gripper should be `close` and no goal for that is in flight
    /// or done. No goal is sent while the driver is not `heard` (its joint
    /// states missing or stale): a goal then would wait out its timeout.
    /// Never blocks.
    pub fn update(&mut self, close: bool, heard: bool) {
        if let Some(rx) = &mut self.pending {
            match rx.try_recv() {
                Err(tokio::sync::oneshot::error::TryRecvError::Empty) => {}
                Err(tokio::sync::oneshot::error::TryRecvError::Closed) => {
                    self.went_wrong("the goal's task ended without an answer".into(), false);
                }
                Ok(Ok(outcome)) if outcome.done() => {
                    self.pending = None;
                    self.counters.done += 1;
                    self.reported = self.asked;
                }
                Ok(Ok(outcome)) => self.went_wrong(
                    format!(
                        "goal ended with status {} at {:.3} (not reached, not stalled)",
                        outcome.status, outcome.position
                    ),
                    false,
                ),
                Ok(Err(e)) => {
                    let refused = e == GoalError::Refused;
                    self.went_wrong(e.to_string(), refused);
                }
            }
        }
        let waiting = self.retry_at.is_some_and(|t| Instant::now() < t);
        if heard && self.asked != Some(close) && !waiting {
            self.send(close);
        }
    }

    fn went_wrong(&mut self, why: String, refused: bool) {
        tracing::warn!(gripper = %self.joint, "{why}");
        if refused {
            self.counters.refused += 1;
        } else {
            self.counters.failed += 1;
        }
        self.last_error = Some(why);
        self.pending = None;
        self.asked = None;
        self.retry_at = Some(Instant::now() + self.retry_after);
    }

    fn send(&mut self, close: bool) {
        self.goals_made += 1;
        let mut id_seed = Sha256::new();
        id_seed.update(self.send_goal.gid);
        id_seed.update(self.goals_made.to_le_bytes());
        let mut goal_id = [0u8; 16];
        goal_id.copy_from_slice(&id_seed.finalize()[..16]);
        let position = if close {
            gripper::CLOSED
        } else {
            gripper::OPEN
        };
        let (Ok(goal), Ok(result)) = (
            self.action.goal_request(goal_id, &self.joint, position),
            self.action.result_request(goal_id),
        ) else {
            self.went_wrong("encoding the goal failed".into(), false);
            return;
        };
        let (tx, rx) = tokio::sync::oneshot::channel();
        let session = self.session.clone();
        let send_goal = self.send_goal.next();
        let get_result = self.get_result.next();
        let (action, timeout) = (self.action, self.timeout);
        tokio::spawn(async move {
            let outcome = run_goal(
                &session,
                action,
                (send_goal, goal),
                (get_result, result),
                timeout,
            )
            .await;
            let _ = tx.send(outcome);
        });
        self.counters.goals += 1;
        self.asked = Some(close);
        self.retry_at = None;
        self.pending = Some(rx);
    }
}

/// Send a goal, then wait for its result (the server answers `get_result`
/// when the goal ends), all within `timeout`.
async fn run_goal(
    session: &zenoh::Session,
    action: GripperAction,
    send_goal: ((String, Attachment), Vec<u8>),
    get_result: ((String, Attachment), Vec<u8>),
    timeout: WallDuration,
) -> GoalOutcome {
    let start = Instant::now();
    let ((key, attachment), request) = send_goal;
    let answer = call(session, &key, &attachment, request, timeout).await?;
    let bad = |why: String| GoalError::Bad {
        service: "send_goal".into(),
        why,
    };
    if !gripper::accepted(&answer).map_err(|e| bad(e.to_string()))? {
        return Err(GoalError::Refused);
    }
    let ((key, attachment), request) = get_result;
    let left = timeout.saturating_sub(start.elapsed());
    let answer = call(session, &key, &attachment, request, left).await?;
    action.outcome(&answer).map_err(|e| GoalError::Bad {
        service: "get_result".into(),
        why: e.to_string(),
    })
}

/// One service call as rmw_zenoh's client makes it: a get on the service's
/// key (all complete queryables, no consolidation) with the request's CDR
/// and attachment; the first reply whose attachment echoes the request's
/// sequence number is the response.
async fn call(
    session: &zenoh::Session,
    key: &str,
    attachment: &Attachment,
    request: Vec<u8>,
    timeout: WallDuration,
) -> Result<Vec<u8>, GoalError> {
    // The service's own name: the segment before the type's.
    let segments: Vec<&str> = key.split('/').collect();
    let service = segments
        .iter()
        .position(|s| s.contains("::"))
        .and_then(|i| i.checked_sub(1))
        .and_then(|i| segments.get(i))
        .map_or_else(|| key.to_owned(), |s| (*s).to_owned());
    let bad = |why: String| GoalError::Bad {
        service: service.clone(),
        why,
    };
    let replies = session
        .get(key)
        .payload(request)
        .attachment(attachment.to_bytes().to_vec())
        .target(zenoh::query::QueryTarget::AllComplete)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .await
        .map_err(|e| bad(e.to_string()))?;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else {
            continue;
        };
        let echoed = sample
            .attachment()
            .map(|a| Attachment::from_bytes(&a.to_bytes()))
            .ok_or_else(|| bad("reply without an attachment".into()))?
            .map_err(|e| bad(e.to_string()))?;
        if echoed.sequence != attachment.sequence {
            return Err(bad(format!(
                "reply for request {}, not {}",
                echoed.sequence, attachment.sequence
            )));
        }
        return Ok(sample.payload().to_bytes().to_vec());
    }
    Err(GoalError::NoAnswer(service))
}
