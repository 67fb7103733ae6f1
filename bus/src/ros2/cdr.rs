//! CDR (XCDR1) payloads as rmw_zenoh sends them: a 4-byte encapsulation
//! header (`00 01 00 00`: CDR, little-endian), then the message laid out by
//! `cdr-encoding` with alignment counted from the byte after the header.

use serde::de::DeserializeOwned;
use serde::Serialize;

/// Encapsulation header of little-endian CDR.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Encapsulation header of big-endian CDR (accepted when decoding).
pub const HEADER_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];
/// Largest payload [`decode`] takes, bytes: far above any joint or
/// calibration message, small enough that a hostile length cannot make a
/// process allocate much. A type that needs more (camera images) names its
/// own bound to [`decode_within`].
pub const MAX_PAYLOAD: usize = 1 << 20;

/// A payload that cannot be encoded or decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Shorter than the header, or longer than the type's bound.
    #[error("CDR payload of {len} bytes: not between 4 and {max}")]
    Size {
        /// The payload's length.
        len: usize,
        /// The bound for its type ([`MAX_PAYLOAD`] unless the type names one).
        max: usize,
    },
    /// Not a plain CDR encapsulation (e.g. XCDR2 or parameter lists).
    #[error("unsupported CDR encapsulation {0:02x?}")]
    Encapsulation([u8; 4]),
    /// The codec's own error (truncated, malformed, wrong type).
    #[error("CDR: {0}")]
    Codec(String),
}

/// Encode `msg` with the little-endian header.
///
/// # Errors
/// [`CdrError::Codec`] for a type the codec cannot lay out.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec::<T, byteorder::LittleEndian>(msg)
        .map_err(|e| CdrError::Codec(e.to_string()))?;
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&HEADER_LE);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decode a payload of at most [`MAX_PAYLOAD`] bytes with either byte
/// order. Trailing padding is allowed (a sender may pad to 4 bytes), other
/// trailing bytes are not checked.
///
/// # Errors
/// [`CdrError`] for a bad size, header or body.
pub fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    decode_within(payload, MAX_PAYLOAD)
}

/// [`decode`] with the type's own bound, `max` bytes, on the payload (a
/// `sensor_msgs/Image` of a 1280×720 colour camera is 2.8 MB).
///
/// # Errors
/// [`CdrError`] for a bad size, header or body.
pub fn decode_within<T: DeserializeOwned>(payload: &[u8], max: usize) -> Result<T, CdrError> {
    if payload.len() < 4 || payload.len() > max {
        return Err(CdrError::Size {
            len: payload.len(),
            max,
        });
    }
    let header = [payload[0], payload[1], payload[2], payload[3]];
    let body = &payload[4..];
    let decoded = match header {
        HEADER_LE => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        HEADER_BE => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        other => return Err(CdrError::Encapsulation(other)),
    };
    decoded
        .map(|(msg, _)| msg)
        .map_err(|e| CdrError::Codec(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::msgs::{Header, Time};

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
            .collect()
    }

    #[test]
    fn a_twist_encodes_to_the_reference_bytes() {
        // geometry_msgs/msg/Twist: two Vector3 of f64, linear.x = 0.1; reference bytes made with
        // Python `rosbags` 0.11.9 (ROS 2 Jazzy type store), an independent CDR library.
        let twist: [[f64; 3]; 2] = [[0.1, 0.0, 0.0], [0.0; 3]];
        let bytes = encode(&twist).expect("encode");
        assert_eq!(
            bytes,
            hex("000100009a9999999999b93f00000000000000000000000000000000000000000000000000000000000000000000000000000000")
        );
        assert_eq!(decode::<[[f64; 3]; 2]>(&bytes).expect("decode"), twist);
    }

    #[test]
    fn a_header_round_trips_in_both_byte_orders() {
        let h = Header {
            stamp: Time {
                sec: 12,
                nanosec: 34,
            },
            frame_id: "camera_optical_frame".into(),
        };
        let le = encode(&h).expect("encode");
        assert_eq!(decode::<Header>(&le).expect("decode"), h);
        let mut be = HEADER_BE.to_vec();
        be.extend(cdr_encoding::to_vec::<_, byteorder::BigEndian>(&h).expect("be"));
        assert_eq!(decode::<Header>(&be).expect("decode be"), h);
    }

    #[test]
    fn malformed_payloads_are_errors_not_panics() {
        let good = encode(&(Header::default(), vec![1.0f64, 2.0])).expect("encode");
        for cut in 0..good.len() {
            assert!(
                decode::<(Header, Vec<f64>)>(&good[..cut]).is_err(),
                "cut at {cut}"
            );
        }
        let mut xcdr2 = good.clone();
        xcdr2[1] = 0x07;
        assert!(matches!(
            decode::<(Header, Vec<f64>)>(&xcdr2),
            Err(CdrError::Encapsulation(_))
        ));
        // A sequence claiming four billion values.
        let mut huge = good;
        let at = huge.len() - 24;
        huge[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<(Header, Vec<f64>)>(&huge).is_err());
        assert_eq!(
            decode::<Header>(&vec![0u8; MAX_PAYLOAD + 1]),
            Err(CdrError::Size {
                len: MAX_PAYLOAD + 1,
                max: MAX_PAYLOAD
            })
        );
        // A type's own bound: larger payloads pass, up to it.
        let big = encode(&vec![7u8; 2 * MAX_PAYLOAD]).expect("encode");
        assert!(decode::<Vec<u8>>(&big).is_err());
        assert_eq!(
            decode_within::<Vec<u8>>(&big, 4 * MAX_PAYLOAD)
                .expect("within")
                .len(),
            2 * MAX_PAYLOAD
        );
        assert!(matches!(
            decode_within::<Vec<u8>>(&big, MAX_PAYLOAD * 2),
            Err(CdrError::Size { .. })
        ));
    }
}
