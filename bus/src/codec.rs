//! The one codec of the bus: serde + bincode 1.3.3 with a byte limit and
//! trailing-byte rejection, behind a small versioned header.
//!
//! Payload layout: `b"BG"`, format version (u8), message kind (u16, little
//! endian), then the bincode body (`bincode::DefaultOptions`: varint
//! integers, little endian). Decoding never panics: every failure is a
//! [`DecodeError`], and a decoded message is validated before it is returned.

use bincode::Options;

use crate::messages::{Invalid, Message};

/// Magic bytes at the start of every payload.
pub const MAGIC: [u8; 2] = *b"BG";
/// Current payload format version.
pub const FORMAT_VERSION: u8 = 1;
/// Largest payload accepted or produced, bytes (header included).
pub const MAX_PAYLOAD: usize = 1 << 20;
const HEADER: usize = 5;

/// Why bytes from the bus were not accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// Fewer bytes than a header.
    #[error("payload of {0} bytes is too short for a header")]
    Truncated(usize),
    /// Larger than [`MAX_PAYLOAD`].
    #[error("payload of {0} bytes exceeds the {MAX_PAYLOAD}-byte limit")]
    TooLarge(usize),
    /// Not a bgbg payload.
    #[error("not a bgbg payload (bad magic)")]
    BadMagic,
    /// A format version this build does not read.
    #[error("payload format version {0} is not supported (this build reads {FORMAT_VERSION})")]
    Version(u8),
    /// Another message type than expected on this key.
    #[error("expected message kind {expected}, got {got}")]
    WrongKind {
        /// Kind of the expected type.
        expected: u16,
        /// Kind found.
        got: u16,
    },
    /// The body did not decode (truncated, malformed, trailing bytes).
    #[error("malformed body: {0}")]
    Body(String),
    /// Decoded, but a value is not acceptable.
    #[error("invalid message: {0}")]
    Invalid(#[from] Invalid),
}

/// Why a message could not be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodeError {
    /// The encoded message would exceed [`MAX_PAYLOAD`].
    #[error("message exceeds the {MAX_PAYLOAD}-byte limit")]
    TooLarge,
    /// Serialisation failed.
    #[error("cannot encode: {0}")]
    Body(String),
}

fn options() -> impl Options {
    bincode::DefaultOptions::new()
        .with_limit((MAX_PAYLOAD - HEADER) as u64)
        .reject_trailing_bytes()
}

/// Encode a message with its header.
///
/// # Errors
/// [`EncodeError`] when the message exceeds the size limit.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, EncodeError> {
    let body = options().serialize(message).map_err(|e| match *e {
        bincode::ErrorKind::SizeLimit => EncodeError::TooLarge,
        other => EncodeError::Body(other.to_string()),
    })?;
    let mut out = Vec::with_capacity(HEADER + body.len());
    out.extend_from_slice(&MAGIC);
    out.push(FORMAT_VERSION);
    out.extend_from_slice(&M::KIND.to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decode and validate a message of type `M`.
///
/// # Errors
/// [`DecodeError`] for anything but a well-formed, valid `M`.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    if bytes.len() > MAX_PAYLOAD {
        return Err(DecodeError::TooLarge(bytes.len()));
    }
    let Some((header, body)) = bytes.split_at_checked(HEADER) else {
        return Err(DecodeError::Truncated(bytes.len()));
    };
    if header[..2] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    if header[2] != FORMAT_VERSION {
        return Err(DecodeError::Version(header[2]));
    }
    let kind = u16::from_le_bytes([header[3], header[4]]);
    if kind != M::KIND {
        return Err(DecodeError::WrongKind {
            expected: M::KIND,
            got: kind,
        });
    }
    let message: M = options()
        .deserialize(body)
        .map_err(|e| DecodeError::Body(e.to_string()))?;
    message.validate()?;
    Ok(message)
}

/// The message kind in a payload header, if it has one (for tools that
/// decode whatever arrives).
#[must_use]
pub fn peek_kind(bytes: &[u8]) -> Option<u16> {
    (bytes.len() >= HEADER && bytes[..2] == MAGIC && bytes[2] == FORMAT_VERSION)
        .then(|| u16::from_le_bytes([bytes[3], bytes[4]]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{
        Detections, Gripper, HandTarget, Phase, SubGoalMsg, TagDetection, WirePose,
    };
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use proptest::prelude::*;

    fn table_pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    fn subgoal() -> SubGoalMsg {
        SubGoalMsg {
            arm: 1,
            seq: 42,
            stamp_us: 1_700_000_000_000_000,
            component: Some(3),
            energy: 0.25,
            holding: false,
            phase: Phase::Approach,
            snapshot_seq: 7,
        }
    }

    #[test]
    fn round_trip() {
        let m = subgoal();
        let bytes = encode(&m).expect("encode");
        assert_eq!(peek_kind(&bytes), Some(SubGoalMsg::KIND));
        assert_eq!(decode::<SubGoalMsg>(&bytes), Ok(m));
    }

    #[test]
    fn every_kind_of_bad_input_is_an_error() {
        let bytes = encode(&subgoal()).expect("encode");
        assert_eq!(
            decode::<SubGoalMsg>(&bytes[..3]),
            Err(DecodeError::Truncated(3))
        );
        assert!(matches!(
            decode::<SubGoalMsg>(&bytes[..bytes.len() - 1]),
            Err(DecodeError::Body(_))
        ));
        let mut trailing = bytes.clone();
        trailing.push(0);
        assert!(matches!(
            decode::<SubGoalMsg>(&trailing),
            Err(DecodeError::Body(_))
        ));
        let mut magic = bytes.clone();
        magic[0] = b'X';
        assert_eq!(decode::<SubGoalMsg>(&magic), Err(DecodeError::BadMagic));
        let mut version = bytes.clone();
        version[2] = 9;
        assert_eq!(decode::<SubGoalMsg>(&version), Err(DecodeError::Version(9)));
        assert!(matches!(
            decode::<HandTarget>(&bytes),
            Err(DecodeError::WrongKind { .. })
        ));
        assert!(matches!(
            decode::<SubGoalMsg>(&vec![0u8; MAX_PAYLOAD + 1]),
            Err(DecodeError::TooLarge(_))
        ));
        let nan = SubGoalMsg {
            energy: f64::NAN,
            ..subgoal()
        };
        assert!(matches!(
            decode::<SubGoalMsg>(&encode(&nan).expect("encode")),
            Err(DecodeError::Invalid(_))
        ));
        let target = HandTarget {
            arm: 0,
            seq: 1,
            stamp_us: 1,
            pose: WirePose {
                x: f64::INFINITY,
                ..WirePose::from_isometry(&table_pose(0.0, 0.0, 0.0, 0.0))
            },
            gripper: Gripper::Open,
        };
        assert!(matches!(
            decode::<HandTarget>(&encode(&target).expect("encode")),
            Err(DecodeError::Invalid(_))
        ));
    }

    #[test]
    fn a_huge_length_prefix_does_not_allocate_unbounded() {
        // Header + a vec length claiming 2^60 elements.
        let mut bytes = MAGIC.to_vec();
        bytes.push(FORMAT_VERSION);
        bytes.extend_from_slice(&Detections::KIND.to_le_bytes());
        bytes.extend_from_slice(&[1, 1]); // seq, stamp (varint)
        bytes.push(253); // varint u64 marker
        bytes.extend_from_slice(&(1u64 << 60).to_le_bytes());
        assert!(matches!(
            decode::<Detections>(&bytes),
            Err(DecodeError::Body(_))
        ));
    }

    #[test]
    fn oversized_messages_are_refused_at_encode() {
        let tag = TagDetection {
            tag_id: 1,
            pose: WirePose::from_isometry(&table_pose(0.0, 0.0, 0.0, 0.0)),
            quality: 1.0,
        };
        let big = Detections {
            seq: 0,
            stamp_us: 0,
            tags: vec![tag; 30_000],
        };
        assert_eq!(encode(&big), Err(EncodeError::TooLarge));
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
            let _ = decode::<SubGoalMsg>(&bytes);
            let _ = decode::<Detections>(&bytes);
            let _ = decode::<HandTarget>(&bytes);
        }

        #[test]
        fn corrupted_payloads_never_panic(flip in 0usize..64, value in any::<u8>()) {
            let mut bytes = encode(&subgoal()).expect("encode");
            let i = flip % bytes.len();
            bytes[i] = value;
            let _ = decode::<SubGoalMsg>(&bytes);
        }
    }
}
