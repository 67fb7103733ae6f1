//! CDR (XCDR1) payloads as rmw_zenoh sends them: a 4-byte encapsulation
//! header (`00 01 00 00`: CDR, little-endian), then the message laid out by
//! `cdr-encoding` with alignment counted from the byte after the header.

use serde::de::DeserializeOwned;
use serde::Serialize;

/// Encapsulation header of little-endian CDR.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Encapsulation header of big-endian CDR (accepted when decoding).
pub const HEADER_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];
/// Largest payload decoded, bytes: far above any joint message, small
/// enough that a hostile length cannot make the bridge allocate much.
pub const MAX_PAYLOAD: usize = 1 << 20;

/// A payload that cannot be encoded or decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Shorter than the header, or longer than [`MAX_PAYLOAD`].
    #[error("CDR payload of {0} bytes: not between 4 and {MAX_PAYLOAD}")]
    Size(usize),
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

/// Decode a payload with either byte order. Trailing padding is allowed (a
/// sender may pad to 4 bytes), other trailing bytes are not checked.
///
/// # Errors
/// [`CdrError`] for a bad size, header or body.
pub fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    if payload.len() < 4 || payload.len() > MAX_PAYLOAD {
        return Err(CdrError::Size(payload.len()));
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
    use crate::gen3::HOME;
    use crate::ros2::msgs::{Duration, JointState, JointTrajectory, JointTrajectoryPoint};

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
            .collect()
    }

    /// Reference bytes made with Python `rosbags` 0.11.9 (Jazzy type store), an independent CDR
    /// library (rosbags, ROS 2 Jazzy type store).
    const TRAJECTORY_AT_HOME: &str = "000100000000000000000000010000000000000007000000080000006a6f696e745f3100080000006a6f696e745f3200080000006a6f696e745f3300080000006a6f696e745f3400080000006a6f696e745f3500080000006a6f696e745f3600080000006a6f696e745f370001000000070000000000000000000000a4703d0ad7a3d03f1f85eb51b81e0940295c8fc2f52802c00000000000000000b81e85eb51b8ee3f1f85eb51b81ef93f0000000000000000000000000000000000e1f505";

    fn at_home() -> JointTrajectory {
        JointTrajectory {
            joint_names: (1..=7).map(|i| format!("joint_{i}")).collect(),
            points: vec![JointTrajectoryPoint {
                positions: HOME.to_vec(),
                time_from_start: Duration::from_secs(0.1).expect("duration"),
                ..JointTrajectoryPoint::default()
            }],
            ..JointTrajectory::default()
        }
    }

    #[test]
    fn a_joint_trajectory_encodes_to_the_reference_bytes() {
        let bytes = encode(&at_home()).expect("encode");
        assert_eq!(bytes.len(), 192);
        assert_eq!(bytes, hex(TRAJECTORY_AT_HOME));
        let back: JointTrajectory = decode(&bytes).expect("decode");
        assert_eq!(back, at_home());
    }

    #[test]
    fn a_twist_encodes_to_the_reference_bytes() {
        // geometry_msgs/msg/Twist: two Vector3 of f64, linear.x = 0.1.
        let twist: [[f64; 3]; 2] = [[0.1, 0.0, 0.0], [0.0; 3]];
        let bytes = encode(&twist).expect("encode");
        assert_eq!(
            bytes,
            hex("000100009a9999999999b93f00000000000000000000000000000000000000000000000000000000000000000000000000000000")
        );
    }

    #[test]
    fn a_joint_state_round_trips_in_both_byte_orders() {
        let js = JointState {
            name: vec!["joint_1".into(), "joint_2".into()],
            position: vec![0.5, -1.25],
            velocity: vec![0.0, 0.1],
            ..JointState::default()
        };
        let le = encode(&js).expect("encode");
        assert_eq!(decode::<JointState>(&le).expect("decode"), js);
        let mut be = HEADER_BE.to_vec();
        be.extend(cdr_encoding::to_vec::<_, byteorder::BigEndian>(&js).expect("be"));
        assert_eq!(decode::<JointState>(&be).expect("decode be"), js);
    }

    #[test]
    fn malformed_payloads_are_errors_not_panics() {
        let good = encode(&at_home()).expect("encode");
        for cut in [0, 3, 4, 10, 50, 191] {
            assert!(
                decode::<JointTrajectory>(&good[..cut]).is_err(),
                "cut at {cut}"
            );
        }
        let mut xcdr2 = good.clone();
        xcdr2[1] = 0x07;
        assert!(matches!(
            decode::<JointTrajectory>(&xcdr2),
            Err(CdrError::Encapsulation(_))
        ));
        // A sequence claiming four billion names.
        let mut huge = good;
        huge[20..24].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<JointTrajectory>(&huge).is_err());
        assert!(matches!(
            decode::<JointState>(&vec![0u8; MAX_PAYLOAD + 1]),
            Err(CdrError::Size(_))
        ));
    }
}
