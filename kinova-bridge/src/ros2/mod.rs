//! ROS 2's wire format as rmw_zenoh puts it on zenoh, for talking to
//! ros2_kortex's controllers without a ROS install: the message types the
//! bridge exchanges, their CDR encoding, the 33-byte attachment every sample
//! carries, the key expressions and liveliness tokens, what is streamed to
//! the trajectory controller and the rules it must pass, and what the ROS
//! graph holds (`docs/kinova.md`). Pure: bytes in, bytes out.

pub mod attachment;
pub mod cdr;
pub mod graph;
pub mod gripper;
pub mod keys;
pub mod liveliness;
pub mod msgs;
pub mod stream;
pub mod type_hash;

pub use attachment::Attachment;
pub use cdr::{decode, encode, CdrError};
pub use msgs::{Duration, Header, JointState, JointTrajectory, JointTrajectoryPoint, Time};
