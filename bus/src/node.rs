//! What every bgbg process does on the bus: open its session, hold a
//! liveliness token `<prefix>/alive/<role>/<name>`, answer JSON status queries
//! on `<prefix>/status/<role>/<name>`, count what it received and dropped,
//! and decode bus input without ever panicking.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::bytes::Encoding;
use zenoh::handlers::{FifoChannel, FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::sample::Sample;
use zenoh::Session;

use crate::codec::{decode, encode, DecodeError};
use crate::keys::{Keys, Role};
use crate::messages::Message;
use crate::session::{encoding_of, qos_for, BusConfig};

/// How often a process logs about bad samples at most (the count is exact).
const BAD_SAMPLE_LOG_INTERVAL: Duration = Duration::from_secs(5);

/// Why a node could not join the bus.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The configuration was rejected.
    #[error("bus configuration: {0}")]
    Config(String),
    /// zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zerr(e: impl std::fmt::Display) -> NodeError {
    NodeError::Zenoh(e.to_string())
}

#[derive(Debug, Default)]
struct StatusState {
    counters: BTreeMap<String, u64>,
    fields: BTreeMap<String, serde_json::Value>,
    last_error: Option<String>,
    last_bad_log: Option<Instant>,
}

/// The JSON a status query returns.
#[derive(Debug, Clone, Serialize)]
pub struct StatusReport {
    /// Process role.
    pub role: String,
    /// Process name.
    pub name: String,
    /// bgbg version.
    pub version: String,
    /// Seconds since the process joined the bus.
    pub uptime_s: f64,
    /// Event counters (received, published, dropped_bad_sample, ...).
    pub counters: BTreeMap<String, u64>,
    /// Last error, if any.
    pub last_error: Option<String>,
    /// Role-specific fields (an arm's current sub-goal, ...).
    #[serde(flatten)]
    pub fields: BTreeMap<String, serde_json::Value>,
}

/// A process's status report as it is being kept: counters, role-specific
/// fields and the last error. Cheap to clone: a handle that a subscriber's
/// or a queryable's callback keeps to report through its node
/// ([`Node::status`]).
#[derive(Debug, Clone, Default)]
pub struct NodeStatus {
    state: Arc<Mutex<StatusState>>,
}

impl NodeStatus {
    fn with<R>(&self, f: impl FnOnce(&mut StatusState) -> R) -> R {
        let mut st = self
            .state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        f(&mut st)
    }

    /// Add one to a status counter.
    pub fn count(&self, counter: &str) {
        self.with(|st| *st.counters.entry(counter.to_owned()).or_default() += 1);
    }

    /// A status counter's value.
    #[must_use]
    pub fn counter(&self, counter: &str) -> u64 {
        self.with(|st| st.counters.get(counter).copied().unwrap_or(0))
    }

    /// Set a role-specific status field.
    pub fn set_field(&self, key: &str, value: serde_json::Value) {
        self.with(|st| {
            st.fields.insert(key.to_owned(), value);
        });
    }

    /// A role-specific status field's value.
    #[must_use]
    pub fn field(&self, key: &str) -> Option<serde_json::Value> {
        self.with(|st| st.fields.get(key).cloned())
    }

    /// Record an error for the status report and the log.
    pub fn set_error(&self, message: impl Into<String>) {
        let message = message.into();
        tracing::warn!("{message}");
        self.with(|st| st.last_error = Some(message));
    }

    /// Decode a payload that came on `key` as `M`. A bad payload is dropped:
    /// counted under `dropped_bad_sample`, remembered as the last error, and
    /// logged at most once per interval.
    pub fn decode_payload<M: Message>(&self, key: &str, bytes: &[u8]) -> Option<M> {
        match decode::<M>(bytes) {
            Ok(m) => {
                self.count("received");
                Some(m)
            }
            Err(e) => {
                self.bad_sample(key, &e);
                None
            }
        }
    }

    /// [`NodeStatus::decode_payload`] of a sample.
    pub fn decode_sample<M: Message>(&self, sample: &Sample) -> Option<M> {
        self.decode_payload(sample.key_expr().as_str(), &sample.payload().to_bytes())
    }

    fn bad_sample(&self, key: &str, error: &DecodeError) {
        let message = format!("dropped a bad sample on {key}: {error}");
        let log = self.with(|st| {
            *st.counters
                .entry("dropped_bad_sample".to_owned())
                .or_default() += 1;
            st.last_error = Some(message.clone());
            let due = st
                .last_bad_log
                .is_none_or(|t| t.elapsed() >= BAD_SAMPLE_LOG_INTERVAL);
            if due {
                st.last_bad_log = Some(Instant::now());
            }
            due
        });
        if log {
            tracing::warn!("{message} (further ones counted in status)");
        }
    }

    fn report(&self, role: &str, name: &str, started: Instant) -> StatusReport {
        self.with(|st| StatusReport {
            role: role.to_owned(),
            name: name.to_owned(),
            version: env!("CARGO_PKG_VERSION").to_owned(),
            uptime_s: started.elapsed().as_secs_f64(),
            counters: st.counters.clone(),
            last_error: st.last_error.clone(),
            fields: st.fields.clone(),
        })
    }
}

/// One process on the bus.
pub struct Node {
    session: Session,
    keys: Keys,
    role: Role,
    name: String,
    started: Instant,
    status: NodeStatus,
    _token: LivelinessToken,
}

impl std::fmt::Debug for Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Node")
            .field("role", &self.role)
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl Node {
    /// Join the cell: open the session, declare the liveliness token and the
    /// status queryable.
    ///
    /// # Errors
    /// [`NodeError`] when the configuration is rejected or zenoh fails.
    pub async fn open(
        bus: &BusConfig,
        keys: Keys,
        role: Role,
        name: &str,
    ) -> Result<Self, NodeError> {
        Keys::check_name(name).map_err(|e| NodeError::Config(e.to_string()))?;
        let config = bus.to_zenoh().map_err(NodeError::Config)?;
        let session = zenoh::open(config).await.map_err(zerr)?;
        let token = session
            .liveliness()
            .declare_token(keys.alive(role, name))
            .await
            .map_err(zerr)?;
        let status = NodeStatus::default();
        let started = Instant::now();
        let queryable = session
            .declare_queryable(keys.status(role, name))
            .await
            .map_err(zerr)?;
        let report_status = status.clone();
        let (role_s, name_s) = (role.as_str().to_owned(), name.to_owned());
        let own_key = keys.status(role, name);
        tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let report = report_status.report(&role_s, &name_s, started);
                let json = serde_json::to_string(&report).unwrap_or_else(|_| "{}".to_owned());
                // Reply on our own key, not the query's (it may be a
                // wildcard), so replies of different processes stay apart.
                if let Err(e) = query
                    .reply(own_key.clone(), json)
                    .encoding(Encoding::APPLICATION_JSON)
                    .await
                {
                    tracing::debug!("status reply failed: {e}");
                }
            }
        });
        Ok(Self {
            session,
            keys,
            role,
            name: name.to_owned(),
            started,
            status,
            _token: token,
        })
    }

    /// The zenoh session.
    #[must_use]
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The cell's keys.
    #[must_use]
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// This process's name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Time since the node joined the bus.
    #[must_use]
    pub fn uptime(&self) -> Duration {
        self.started.elapsed()
    }

    /// The node's status report, as a handle callbacks can keep.
    #[must_use]
    pub fn status(&self) -> &NodeStatus {
        &self.status
    }

    /// Add one to a status counter ([`NodeStatus::count`]).
    pub fn count(&self, counter: &str) {
        self.status.count(counter);
    }

    /// A status counter's value ([`NodeStatus::counter`]).
    #[must_use]
    pub fn counter(&self, counter: &str) -> u64 {
        self.status.counter(counter)
    }

    /// Set a role-specific status field ([`NodeStatus::set_field`]).
    pub fn set_field(&self, key: &str, value: serde_json::Value) {
        self.status.set_field(key, value);
    }

    /// Record an error for the status report and the log
    /// ([`NodeStatus::set_error`]).
    pub fn set_error(&self, message: impl Into<String>) {
        self.status.set_error(message);
    }

    /// Decode a sample as `M`; a bad one is dropped and counted
    /// ([`NodeStatus::decode_sample`]).
    pub fn decode_sample<M: Message>(&self, sample: &Sample) -> Option<M> {
        self.status.decode_sample(sample)
    }

    /// Declare a publisher for `M` on `key` with the QoS of its stream
    /// ([`Message::STREAM`]) and the message type's encoding.
    ///
    /// # Errors
    /// [`NodeError::Zenoh`].
    pub async fn publisher<M: Message>(&self, key: String) -> Result<TypedPublisher<M>, NodeError> {
        let qos = qos_for(M::STREAM);
        let publisher = self
            .session
            .declare_publisher(key)
            .encoding(encoding_of::<M>())
            .priority(qos.priority)
            .congestion_control(qos.congestion_control)
            .express(qos.express)
            .await
            .map_err(zerr)?;
        Ok(TypedPublisher {
            publisher,
            _type: std::marker::PhantomData,
        })
    }

    /// Declare a subscriber for `M` on `key` (a key expression, wildcards
    /// allowed) that keeps samples as `queue` says. Its reads decode with the
    /// bus codec and drop bad samples, counted in this node's status
    /// ([`NodeStatus::decode_sample`]): a subscriber never returns bytes.
    ///
    /// # Errors
    /// [`NodeError::Zenoh`].
    pub async fn subscriber<M: Message>(
        &self,
        key: String,
        queue: Queue,
    ) -> Result<TypedSubscriber<M>, NodeError> {
        let declare = self.session.declare_subscriber(key);
        let inner = match queue {
            Queue::Latest(n) => Inner::Ring(
                declare
                    .with(RingChannel::new(n.max(1)))
                    .await
                    .map_err(zerr)?,
            ),
            Queue::Fifo(n) => Inner::Fifo(
                declare
                    .with(FifoChannel::new(n.max(1)))
                    .await
                    .map_err(zerr)?,
            ),
        };
        Ok(TypedSubscriber {
            inner,
            status: self.status.clone(),
            _type: std::marker::PhantomData,
        })
    }

    /// The node's role.
    #[must_use]
    pub fn role(&self) -> Role {
        self.role
    }
}

/// A publisher of one message type.
pub struct TypedPublisher<M> {
    publisher: Publisher<'static>,
    _type: std::marker::PhantomData<fn(&M)>,
}

impl<M: Message> TypedPublisher<M> {
    /// Encode and publish.
    ///
    /// # Errors
    /// A message when encoding or sending fails.
    pub async fn put(&self, message: &M) -> Result<(), String> {
        // zenoh resolves a put at once (its future is `ready(wait())`).
        self.put_now(message)
    }

    /// Encode and publish from synchronous code (a subscriber callback).
    /// Never waits on the network for a `Drop` stream.
    ///
    /// # Errors
    /// A message when encoding or sending fails.
    pub fn put_now(&self, message: &M) -> Result<(), String> {
        use zenoh::Wait;
        let bytes = encode(message).map_err(|e| e.to_string())?;
        self.publisher.put(bytes).wait().map_err(|e| e.to_string())
    }
}

/// How a [`TypedSubscriber`] keeps the samples it has not been asked for yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Queue {
    /// The newest `n`: a newer sample pushes out the oldest (latest-value
    /// streams: snapshots, states, frames).
    Latest(usize),
    /// Up to `n` in arrival order; when full, the sender's side waits or
    /// drops by the stream's QoS (streams where each sample counts).
    Fifo(usize),
}

enum Inner {
    Ring(Subscriber<RingChannelHandler<Sample>>),
    Fifo(Subscriber<FifoChannelHandler<Sample>>),
}

/// A subscriber of one message type ([`Node::subscriber`]).
pub struct TypedSubscriber<M> {
    inner: Inner,
    status: NodeStatus,
    _type: std::marker::PhantomData<fn() -> M>,
}

impl<M> std::fmt::Debug for TypedSubscriber<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TypedSubscriber")
            .field("type", &std::any::type_name::<M>())
            .finish_non_exhaustive()
    }
}

impl<M: Message> TypedSubscriber<M> {
    fn try_sample(&self) -> Option<Sample> {
        match &self.inner {
            Inner::Ring(s) => s.try_recv().ok().flatten(),
            Inner::Fifo(s) => s.try_recv().ok().flatten(),
        }
    }

    /// The next message already received, with the key it came on, if any
    /// (bad samples are skipped and counted).
    pub fn try_recv_keyed(&self) -> Option<(String, M)> {
        while let Some(sample) = self.try_sample() {
            if let Some(m) = self.status.decode_sample(&sample) {
                return Some((sample.key_expr().as_str().to_owned(), m));
            }
        }
        None
    }

    /// The next message already received, if any (bad samples are skipped
    /// and counted).
    pub fn try_recv(&self) -> Option<M> {
        self.try_recv_keyed().map(|(_, m)| m)
    }

    /// Every message received and not read yet, oldest first.
    pub fn drain(&self) -> impl Iterator<Item = M> + '_ {
        std::iter::from_fn(|| self.try_recv())
    }

    /// The newest message received and not read yet (older ones are read
    /// and dropped).
    pub fn latest(&self) -> Option<M> {
        self.drain().last()
    }

    /// Wait for the next message, with its key; `None` once the subscriber
    /// is closed (the session ended).
    pub async fn recv_keyed(&self) -> Option<(String, M)> {
        loop {
            let sample = match &self.inner {
                Inner::Ring(s) => s.recv_async().await.ok()?,
                Inner::Fifo(s) => s.recv_async().await.ok()?,
            };
            if let Some(m) = self.status.decode_sample(&sample) {
                return Some((sample.key_expr().as_str().to_owned(), m));
            }
        }
    }

    /// Wait for the next message; `None` once the subscriber is closed.
    pub async fn recv(&self) -> Option<M> {
        self.recv_keyed().await.map(|(_, m)| m)
    }
}
