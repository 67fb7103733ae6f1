//! The bgbg message bus: key expressions, message types, the one bounded
//! codec, and the zenoh session settings of a cell. The public interface of
//! a running cell is documented in `docs/bus.md`.
//!
//! Two layers:
//! - **The wire** ([`messages`], [`codec`], [`keys`], [`estop`]'s rule): plain
//!   data, serde and bincode, no I/O. It builds without zenoh
//!   (`default-features = false`), which is all the planner, the world model
//!   and an offline decoder of recordings need.
//! - **The session** (feature `session`, on by default: [`session`],
//!   [`node`], [`estop_latch`], [`cli`]): a process on zenoh, its liveliness
//!   token, status queryable, typed publishers and subscribers.
//! - **ROS 2's wire** (feature `ros2`: [`ros2`](mod@ros2)): rmw_zenoh's CDR payloads,
//!   attachments, keys, type hashes and liveliness tokens, for processes
//!   that talk to ROS 2 nodes.
//!
//! ```
//! use bus::{decode, encode, Gripper, HandTarget, WirePose};
//! use nalgebra::Isometry3;
//!
//! let target = HandTarget {
//!     arm: 0,
//!     seq: 1,
//!     stamp_us: 0,
//!     pose: WirePose::from_isometry(&Isometry3::translation(0.4, 0.0, 0.2)),
//!     gripper: Gripper::Open,
//! };
//! let bytes = encode(&target).expect("a valid target encodes");
//! assert_eq!(decode::<HandTarget>(&bytes).expect("and decodes"), target);
//! ```

pub mod codec;
pub mod estop;
pub mod keys;
pub mod messages;

#[cfg(feature = "session")]
pub mod cli;
#[cfg(feature = "session")]
pub mod estop_latch;
#[cfg(feature = "session")]
pub mod node;
#[cfg(feature = "ros2")]
pub mod ros2;
#[cfg(feature = "session")]
pub mod session;

pub use codec::{decode, encode, DecodeError, EncodeError, MAX_PAYLOAD};
pub use estop::EStopState;
pub use keys::{KeyError, Keys, Role, DEFAULT_PREFIX};
pub use messages::*;

#[cfg(feature = "session")]
pub use estop_latch::EStopLatch;
#[cfg(feature = "session")]
pub use node::{Node, NodeError, NodeStatus, Queue, StatusReport, TypedPublisher, TypedSubscriber};
#[cfg(feature = "session")]
pub use session::{ask_all, encoding_of, qos_for, BusConfig, Qos, DEFAULT_HUB};

/// Wall-clock microseconds since the Unix epoch (the stamp of every message).
#[must_use]
pub fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}
