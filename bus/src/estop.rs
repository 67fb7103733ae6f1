//! The cell's latched e-stop.
//!
//! An operator engages or resets the e-stop by putting an [`EStopMsg`] on
//! `<prefix>/estop` (`bgbg estop [--reset]`). Every process that must obey
//! it, and every process that keeps it for the others, opens an
//! `EStopLatch` on its `Node` (`bus::EStopLatch`, with the `session`
//! feature): the latch subscribes to the key, holds the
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

//!
//! This module is the latch's rule, free of I/O.

use std::time::Duration;

use crate::messages::EStopMsg;

/// How long a latch waits at most at open for the other latches' replies
/// (and how long each query to another latch waits for its reply).
pub const OPEN_QUERY_TIMEOUT: Duration = Duration::from_millis(500);

/// A latch's open returns once no new process has come into view for this
/// long (the peers of a cell connect to each other a few milliseconds after
/// joining the hub).
pub const OPEN_SETTLE: Duration = Duration::from_millis(50);

/// The status field a latch keeps current.
pub const STATUS_FIELD: &str = "estop";

/// What a latch holds, as its owner sees it at a `EStopLatch::poll`.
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

    /// The state held, without marking a change as seen.
    #[must_use]
    pub fn peek_state(&self) -> EStopState {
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
