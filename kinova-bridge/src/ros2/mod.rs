//! ROS 2's wire format as rmw_zenoh puts it on zenoh, for talking to
//! ros2_kortex's controllers without a ROS install (`docs/kinova.md`). The
//! generic parts (CDR, the 33-byte attachment, key expressions, type hashes,
//! liveliness tokens, `Header`/`Time`) are [`bus::ros2`]'s, re-exported
//! here under their old paths; this module adds the message types the
//! bridge exchanges, their keys and type hashes, what is streamed to the
//! trajectory controller and the rules it must pass, the gripper's action,
//! and what the ROS graph holds. Pure: bytes in, bytes out.

pub use bus::ros2::{attachment, cdr, liveliness};

pub mod graph;
pub mod gripper;
pub mod keys;
pub mod msgs;
pub mod stream;
pub mod type_hash;

pub use attachment::Attachment;
pub use cdr::{decode, encode, CdrError};
pub use msgs::{Duration, Header, JointState, JointTrajectory, JointTrajectoryPoint, Time};
