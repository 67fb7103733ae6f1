//! The builtin ROS 2 message types every package's messages hold, field
//! for field as their `.msg` files define them (ROS 2 Jazzy:
//! `builtin_interfaces/msg/Time`, `Duration`, `std_msgs/msg/Header`), so
//! that serde and CDR lay them out as rosidl does.

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0..1e9.
    pub nanosec: u32,
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0..1e9.
    pub nanosec: u32,
}

impl Duration {
    /// From seconds (finite, non-negative, below 2³¹ s); `None` otherwise.
    #[must_use]
    pub fn from_secs(s: f64) -> Option<Self> {
        if !(s.is_finite() && (0.0..2_147_483_647.0).contains(&s)) {
            return None;
        }
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let (sec, nanosec) = (s.floor() as i32, ((s - s.floor()) * 1e9).round() as u32);
        Some(if nanosec >= 1_000_000_000 {
            Self {
                sec: sec + 1,
                nanosec: 0,
            }
        } else {
            Self { sec, nanosec }
        })
    }
}

impl Time {
    /// From nanoseconds since the epoch; `None` past the year 2038.
    #[must_use]
    pub fn from_nanos(ns: u64) -> Option<Self> {
        let sec = i32::try_from(ns / 1_000_000_000).ok()?;
        let nanosec = u32::try_from(ns % 1_000_000_000).ok()?;
        Some(Self { sec, nanosec })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// Stamp.
    pub stamp: Time,
    /// Frame.
    pub frame_id: String,
}

impl Time {
    /// Microseconds since the epoch (bgbg's stamps); `None` before 1970.
    #[must_use]
    pub fn to_micros(self) -> Option<u64> {
        let sec = u64::try_from(self.sec).ok()?;
        Some(sec * 1_000_000 + u64::from(self.nanosec.min(999_999_999)) / 1000)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_header_encodes_as_rosidl_lays_it_out() {
        // stamp {1700000000 s, 5 ns}, frame "cam": i32, u32, string (length with its NUL).
        let h = Header {
            stamp: Time {
                sec: 1_700_000_000,
                nanosec: 5,
            },
            frame_id: "cam".into(),
        };
        let bytes = crate::ros2::encode(&h).expect("encode");
        assert_eq!(
            bytes,
            [0, 1, 0, 0, 0x00, 0xf1, 0x53, 0x65, 5, 0, 0, 0, 4, 0, 0, 0, b'c', b'a', b'm', 0]
        );
        assert_eq!(crate::ros2::decode::<Header>(&bytes).expect("decode"), h);
        assert_eq!(h.stamp.to_micros(), Some(1_700_000_000_000_000));
        assert_eq!(
            Time {
                sec: -1,
                nanosec: 0
            }
            .to_micros(),
            None
        );
        assert_eq!(
            Time::from_nanos(1_700_000_000_123_456_789).and_then(Time::to_micros),
            Some(1_700_000_000_123_456)
        );
    }
}
