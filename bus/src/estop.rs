//! The cell's latched e-stop.
//!
//! An operator engages or resets the e-stop by putting an [`EStopMsg`] on
//! `<prefix>/estop` (`bgbg estop [--reset]`). Every process that must obey
//! it, and every process that keeps it for the others, opens an
//! [`EStopLatch`] on its [`Node`]: the latch subscribes to the key, holds the
//! newest message it has seen, answers queries for it on its own
//! `<prefix>/estop/latch/<role>/<name>`, and keeps the node's status field
//! `estop` current. At open it asks every other latch
//! (`<prefix>/estop/latch/**`) for theirs, and later each process that comes
//! into view (its liveliness token `<prefix>/alive/<role>/<name>`: the peers
//! of a cell connect to each other a few milliseconds after they join the
//! hub, and the hub does not forward queries between them), so a process
//! that starts while the e-stop is engaged starts engaged. The latch lives
//! only in the running processes: a cell started again from nothing starts
//! released.
//!
//! **Ordering rule** ([`Latch::apply`]): a message applies only if its
//! `stamp_us` is not older than that of the message held, so a reset that
//! arrives late (a delayed sample, a slow latch's reply) cannot release an
//! engage stamped after it; at equal stamps an engage wins over a reset.
//! Stamps are the sender's wall clock, so the hosts of a cell must agree on
//! the time (`docs/deploy.md`).

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::codec::encode;
use crate::messages::EStopMsg;
use crate::node::{Node, NodeError, NodeStatus};
use crate::session::{ask_all, encoding_of};

/// How long a latch waits at most at open for the other latches' replies
/// (and how long each query to another latch waits for its reply).
pub const OPEN_QUERY_TIMEOUT: Duration = Duration::from_millis(500);

/// A latch's open returns once no new process has come into view for this
/// long (the peers of a cell connect to each other a few milliseconds after
/// joining the hub).
pub const OPEN_SETTLE: Duration = Duration::from_millis(50);

/// The status field a latch keeps current.
pub const STATUS_FIELD: &str = "estop";

/// What a latch holds, as its owner sees it at a [`EStopLatch::poll`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EStopState {
    /// The e-stop is engaged: nothing may move.
    pub engaged: bool,
    /// The stamp of the message held (when the e-stop was last engaged or
    /// reset), µs since the Unix epoch; `None` when the latch has seen none.
    pub since_us: Option<u64>,
    /// Who sent the message held; `None` when the latch has seen none.
    pub by: Option<String>,
    /// The state differs from the one the previous poll returned (the first
    /// poll: whether the latch holds a message at all).
    pub changed: bool,
}

impl EStopState {
    /// The state as the status field `estop`:
    /// `{"engaged": bool, "since_us": u64|null, "by": str|null}`.
    #[must_use]
    pub fn status_json(&self) -> serde_json::Value {
        serde_json::json!({
            "engaged": self.engaged,
            "since_us": self.since_us,
            "by": self.by,
        })
    }
}

/// What [`Latch::apply`] did with a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// It is held now, and it changed what is held.
    Changed,
    /// It is the message held already.
    Same,
    /// It is older than the message held (or a reset stamped as an engage
    /// held): ignored.
    Older,
}

/// The latch itself, free of I/O: the newest e-stop message seen, by the
/// ordering rule of the module's documentation.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Latch {
    held: Option<EStopMsg>,
    changed: bool,
}

impl Latch {
    /// Take in a message: it is held from now on unless it is older than
    /// the one held (`stamp_us` smaller; at equal stamps a reset does not
    /// replace an engage).
    pub fn apply(&mut self, msg: EStopMsg) -> Applied {
        match &self.held {
            Some(held) if *held == msg => Applied::Same,
            Some(held)
                if msg.stamp_us < held.stamp_us
                    || (msg.stamp_us == held.stamp_us && held.engaged && !msg.engaged) =>
            {
                Applied::Older
            }
            _ => {
                self.held = Some(msg);
                self.changed = true;
                Applied::Changed
            }
        }
    }

    /// The message held, if any.
    #[must_use]
    pub fn held(&self) -> Option<&EStopMsg> {
        self.held.as_ref()
    }

    /// The state held; `changed` says whether a message changed it since
    /// the last call.
    pub fn take_state(&mut self) -> EStopState {
        let mut state = self.peek_state();
        state.changed = std::mem::take(&mut self.changed);
        state
    }

    fn peek_state(&self) -> EStopState {
        self.held
            .as_ref()
            .map_or_else(EStopState::default, |m| EStopState {
                engaged: m.engaged,
                since_us: Some(m.stamp_us),
                by: Some(m.by.clone()),
                changed: self.changed,
            })
    }
}

/// What the latch's callbacks share with its owner.
#[derive(Debug)]
struct Shared {
    latch: Latch,
    status: NodeStatus,
    /// Queries to other latches not answered yet.
    asking: usize,
    /// When the last process came into view (its liveliness token).
    last_peer: Instant,
}

impl Shared {
    fn apply(&mut self, msg: EStopMsg) {
        match self.latch.apply(msg) {
            Applied::Changed => {
                let state = self.latch.peek_state();
                self.status.set_field(STATUS_FIELD, state.status_json());
                let by = state.by.unwrap_or_default();
                if state.engaged {
                    tracing::warn!(%by, "e-stop engaged");
                } else {
                    tracing::info!(%by, "e-stop reset");
                }
            }
            Applied::Same => {}
            Applied::Older => self.status.count("estop_older_ignored"),
        }
    }
}

fn lock(shared: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Asks other latches for what they hold, in the background.
#[derive(Clone)]
struct Asker {
    session: Session,
    shared: Arc<Mutex<Shared>>,
    runtime: tokio::runtime::Handle,
}

impl Asker {
    /// Query `key` (one latch, or all) and apply every reply.
    fn ask(&self, key: String) {
        lock(&self.shared).asking += 1;
        let this = self.clone();
        self.runtime.spawn(async move {
            this.query(&key).await;
            lock(&this.shared).asking -= 1;
        });
    }

    async fn query(&self, key: &str) {
        let status = lock(&self.shared).status.clone();
        match ask_all(&self.session, key, OPEN_QUERY_TIMEOUT).await {
            Ok(samples) => {
                for sample in samples {
                    if let Some(msg) = status.decode_sample::<EStopMsg>(&sample) {
                        lock(&self.shared).apply(msg);
                    }
                }
            }
            Err(e) => status.set_error(format!("e-stop latch query {key}: {e}")),
        }
    }
}

/// A process's hold on the cell's e-stop (see the module's documentation).
/// Dropping it undeclares its subscribers and its queryable.
pub struct EStopLatch {
    shared: Arc<Mutex<Shared>>,
    _subscriber: Subscriber<()>,
    _queryable: Queryable<()>,
    _peers: Subscriber<()>,
}

impl std::fmt::Debug for EStopLatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EStopLatch")
            .field("latch", &lock(&self.shared).latch)
            .finish_non_exhaustive()
    }
}

impl EStopLatch {
    /// Latch the cell's e-stop on `node`: subscribe to `<prefix>/estop`,
    /// declare `<prefix>/estop/latch/<role>/<name>` after the node's role and
    /// name, and take the newest message the other latches hold: those of
    /// `<prefix>/estop/latch/**` at once, and each process's own latch as its
    /// liveliness token comes into view (a process this one connects to
    /// after opening, or one that starts later). `open` returns when those
    /// answers are in and no process has come into view for
    /// [`OPEN_SETTLE`], at most [`OPEN_QUERY_TIMEOUT`] after it began.
    /// Malformed payloads, on the key or in a reply, are counted in the
    /// node's status (`dropped_bad_sample`) and ignored; older messages are
    /// counted under `estop_older_ignored`.
    ///
    /// # Errors
    /// [`NodeError::Zenoh`] when a declaration fails.
    pub async fn open(node: &Node) -> Result<Self, NodeError> {
        let zerr = |e: zenoh::Error| NodeError::Zenoh(e.to_string());
        let began = Instant::now();
        let status = node.status().clone();
        status.set_field(STATUS_FIELD, EStopState::default().status_json());
        let shared = Arc::new(Mutex::new(Shared {
            latch: Latch::default(),
            status: status.clone(),
            asking: 0,
            last_peer: began,
        }));
        let keys = node.keys().clone();
        let on_sample = Arc::clone(&shared);
        let subscriber = node
            .session()
            .declare_subscriber(keys.estop())
            .callback(move |sample| {
                if let Some(msg) = status.decode_sample::<EStopMsg>(&sample) {
                    lock(&on_sample).apply(msg);
                }
            })
            .await
            .map_err(zerr)?;
        let own_key = keys.estop_latch(node.role(), node.name());
        let on_query = Arc::clone(&shared);
        let reply_key = own_key.clone();
        let queryable = node
            .session()
            .declare_queryable(own_key.clone())
            .callback(move |query| reply_held(&on_query, &query, &reply_key))
            .await
            .map_err(zerr)?;
        let asker = Asker {
            session: node.session().clone(),
            shared: Arc::clone(&shared),
            runtime: tokio::runtime::Handle::current(),
        };
        asker.ask(keys.all_estop_latches());
        let on_peer = asker.clone();
        let peers = node
            .session()
            .liveliness()
            .declare_subscriber(keys.alive_all())
            .history(true)
            .callback(move |token| {
                if token.kind() != SampleKind::Put {
                    return;
                }
                let Some(latch) = keys.estop_latch_of_alive(token.key_expr().as_str()) else {
                    return;
                };
                if latch != own_key {
                    lock(&on_peer.shared).last_peer = Instant::now();
                    on_peer.ask(latch);
                }
            })
            .await
            .map_err(zerr)?;
        loop {
            let settled = {
                let s = lock(&shared);
                s.asking == 0 && s.last_peer.elapsed() >= OPEN_SETTLE
            };
            if settled || began.elapsed() >= OPEN_QUERY_TIMEOUT {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        Ok(Self {
            shared,
            _subscriber: subscriber,
            _queryable: queryable,
            _peers: peers,
        })
    }

    /// The e-stop as the latch holds it now, without waiting; `changed`
    /// says whether it changed since the previous poll.
    pub fn poll(&mut self) -> EStopState {
        lock(&self.shared).latch.take_state()
    }

    /// The message the latch holds, if any.
    #[must_use]
    pub fn held(&self) -> Option<EStopMsg> {
        lock(&self.shared).latch.held().cloned()
    }
}

/// Answer a latch query with the message held, encoded with the bus codec,
/// on the latch's own key (nothing when none is held).
fn reply_held(shared: &Mutex<Shared>, query: &Query, own_key: &str) {
    let (held, status) = {
        let s = lock(shared);
        (s.latch.held().cloned(), s.status.clone())
    };
    let Some(msg) = held else {
        return;
    };
    match encode(&msg) {
        Ok(bytes) => {
            if let Err(e) = query
                .reply(own_key, bytes)
                .encoding(encoding_of::<EStopMsg>())
                .wait()
            {
                tracing::debug!("e-stop latch reply failed: {e}");
            }
        }
        Err(e) => status.set_error(format!("encoding the e-stop held: {e}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(stamp_us: u64, engaged: bool) -> EStopMsg {
        EStopMsg {
            seq: 1,
            stamp_us,
            engaged,
            by: "ops@host".into(),
        }
    }

    #[test]
    fn a_latch_holds_the_newest_message_and_a_late_reset_does_not_release_it() {
        let mut latch = Latch::default();
        let first = latch.take_state();
        assert_eq!(first, EStopState::default(), "never seen one: released");
        assert_eq!(latch.apply(msg(100, true)), Applied::Changed);
        let s = latch.take_state();
        assert!(s.engaged && s.changed);
        assert_eq!(s.since_us, Some(100));
        assert_eq!(s.by.as_deref(), Some("ops@host"));
        assert!(!latch.take_state().changed, "changed once per change");
        // The same message again (a re-put): nothing changes.
        assert_eq!(latch.apply(msg(100, true)), Applied::Same);
        assert!(!latch.take_state().changed);
        // A reset stamped before the engage, arriving after it: ignored.
        assert_eq!(latch.apply(msg(99, false)), Applied::Older);
        // At the same stamp an engage wins over a reset.
        assert_eq!(latch.apply(msg(100, false)), Applied::Older);
        assert!(latch.take_state().engaged);
        // A newer reset releases it.
        assert_eq!(latch.apply(msg(101, false)), Applied::Changed);
        let s = latch.take_state();
        assert!(!s.engaged && s.changed);
        assert_eq!(s.since_us, Some(101));
        // A reset held, an engage at the same stamp applies.
        assert_eq!(latch.apply(msg(101, true)), Applied::Changed);
        assert!(latch.take_state().engaged);
    }

    #[test]
    fn the_status_field_is_engaged_since_and_by() {
        assert_eq!(
            EStopState::default().status_json(),
            serde_json::json!({"engaged": false, "since_us": null, "by": null})
        );
        let mut latch = Latch::default();
        latch.apply(msg(7, true));
        assert_eq!(
            latch.take_state().status_json(),
            serde_json::json!({"engaged": true, "since_us": 7, "by": "ops@host"})
        );
    }
}
