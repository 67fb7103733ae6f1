//! ROS 2's wire format as rmw_zenoh puts it on zenoh, for talking to ROS 2
//! nodes without a ROS install (feature `ros2`): CDR payloads, the 33-byte
//! attachment every sample carries, the key expressions and domain rules,
//! REP-2011 type hashes, liveliness tokens, and the builtin message types
//! every ROS package uses (`std_msgs/Header`, `builtin_interfaces/Time`).
//! Nothing here knows a particular ROS package: kinova-bridge adds
//! ros2_kortex's messages, tag-filter `sensor_msgs`' images
//! (`docs/kinova.md`, `docs/perception.md`). Pure: bytes in, bytes out.

pub mod attachment;
pub mod cdr;
pub mod keys;
pub mod liveliness;
pub mod msgs;
pub mod type_hash;

pub use attachment::Attachment;
pub use cdr::{decode, decode_within, encode, CdrError};
pub use keys::{Distro, RosType};
pub use msgs::{Duration, Header, Time};
