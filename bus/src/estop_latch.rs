//! The e-stop latch of a process on the bus: [`crate::estop::Latch`] kept
//! by the node's callbacks (see [`crate::estop`] for the rule and the keys).

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::codec::encode;
use crate::estop::{Applied, EStopState, Latch, OPEN_QUERY_TIMEOUT, OPEN_SETTLE, STATUS_FIELD};
use crate::messages::EStopMsg;
use crate::node::{Node, NodeError, NodeStatus};
use crate::session::{ask_all, encoding_of};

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
