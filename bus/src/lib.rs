//! The bgbg message bus: key expressions, message types, the one bounded
//! codec, and the zenoh session settings of a cell. The public interface of
//! a running cell is documented in `docs/bus.md`.

pub mod cli;
pub mod codec;
pub mod estop;
pub mod keys;
pub mod messages;
pub mod node;
pub mod session;

pub use codec::{decode, encode, DecodeError, EncodeError, MAX_PAYLOAD};
pub use estop::{EStopLatch, EStopState};
pub use keys::{KeyError, Keys, Role, DEFAULT_PREFIX};
pub use messages::*;
pub use node::{Node, NodeError, NodeStatus, StatusReport, TypedPublisher};
pub use session::{ask_all, encoding_of, qos_for, BusConfig, Qos, Stream, DEFAULT_HUB};

/// Wall-clock microseconds since the Unix epoch (the stamp of every message).
#[must_use]
pub fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}
