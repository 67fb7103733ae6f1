//! The one codec of the bus: serde + bincode 1.3.3 with a byte limit and
//! trailing-byte rejection, behind a small versioned header.
//!
//! Payload layout: `b"BG"`, the message type's version (u8,
//! [`Message::VERSION`]), message kind (u16, little endian), then the
//! bincode body (`bincode::DefaultOptions`: varint integers, little endian).
//! Decoding never panics: every failure is a [`DecodeError`], and a decoded
//! message is validated before it is returned.
//!
//! Versions are per message type: a type whose layout changes bumps its own
//! [`Message::VERSION`] and reads its older bodies in
//! [`Message::decode_older`], usually by decoding the old layout as a legacy
//! struct and converting it ([`older`]); so recordings of older payloads
//! stay readable, and the other types' payloads do not change.

use bincode::Options;
use serde::de::DeserializeOwned;

use crate::messages::{Invalid, Message};

/// Magic bytes at the start of every payload.
pub const MAGIC: [u8; 2] = *b"BG";
/// The version every message type started at, and the default of
/// [`Message::VERSION`]: a payload's version byte is its type's own.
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
    /// A version of the message type this build does not read (newer than
    /// its [`Message::VERSION`], 0, or an older one it has no reader for).
    #[error("payload version {0} of this message kind is not supported by this build")]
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
    out.push(M::VERSION);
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
    let kind = u16::from_le_bytes([header[3], header[4]]);
    if kind != M::KIND {
        return Err(DecodeError::WrongKind {
            expected: M::KIND,
            got: kind,
        });
    }
    let message: M = match header[2] {
        v if v == M::VERSION => body_as(body)?,
        v if (FORMAT_VERSION..M::VERSION).contains(&v) => M::decode_older(v, body)?,
        v => return Err(DecodeError::Version(v)),
    };
    message.validate()?;
    Ok(message)
}

/// A bincode body decoded as `T`, bounded and with trailing bytes refused
/// as for the current version.
fn body_as<T: DeserializeOwned>(body: &[u8]) -> Result<T, DecodeError> {
    options()
        .deserialize(body)
        .map_err(|e| DecodeError::Body(e.to_string()))
}

/// An older version's body decoded as its legacy layout `L` and converted
/// to the current type `M`: what most [`Message::decode_older`]s are.
///
/// # Errors
/// [`DecodeError::Body`] when the body is not a well-formed `L`.
pub fn older<L: DeserializeOwned + Into<M>, M>(body: &[u8]) -> Result<M, DecodeError> {
    body_as::<L>(body).map(Into::into)
}

/// The message kind in a payload header, if it has one (for tools that
/// decode whatever arrives; any version: [`decode`] judges it).
#[must_use]
pub fn peek_kind(bytes: &[u8]) -> Option<u16> {
    peek_header(bytes).map(|(kind, _)| kind)
}

/// The message kind and version in a payload header, if it has one.
#[must_use]
pub fn peek_header(bytes: &[u8]) -> Option<(u16, u8)> {
    (bytes.len() >= HEADER && bytes[..2] == MAGIC)
        .then(|| (u16::from_le_bytes([bytes[3], bytes[4]]), bytes[2]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{
        Detections, DetectionsV1, Gripper, HandTarget, Phase, SubGoalMsg, TagDetection,
        TagDetectionV1, WirePose,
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
        bytes.push(Detections::VERSION);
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
            reprojection_px: 0.1,
            ambiguity: 0.5,
        };
        let big = Detections {
            seq: 0,
            stamp_us: 0,
            tags: vec![tag; 30_000],
        };
        assert_eq!(encode(&big), Err(EncodeError::TooLarge));
    }

    /// What a version-1 `bgbg.Detections` payload was, byte for byte: the
    /// header with version 1, then the old layout (no fit per tag), as a
    /// recording made before version 2 holds it.
    fn detections_v1_bytes(old: &DetectionsV1) -> Vec<u8> {
        let mut bytes = MAGIC.to_vec();
        bytes.push(1);
        bytes.extend_from_slice(&Detections::KIND.to_le_bytes());
        bytes.extend_from_slice(&options().serialize(old).expect("serialise"));
        bytes
    }

    #[test]
    fn a_version_1_detections_payload_decodes_with_its_fit_unknown() {
        let pose = WirePose::from_isometry(&table_pose(0.1, -0.2, 1.4, 0.3));
        let old = DetectionsV1 {
            seq: 7,
            stamp_us: 1_700_000_000_000_000,
            tags: vec![
                TagDetectionV1 {
                    tag_id: 3,
                    pose,
                    quality: 41.5,
                },
                TagDetectionV1 {
                    tag_id: 9,
                    pose,
                    quality: 12.0,
                },
            ],
        };
        let bytes = detections_v1_bytes(&old);
        // The old layout by hand: varint seq (7), varint stamp (0xFD and 8
        // bytes), varint tag count (2), then per tag a varint id, 7 f64 and
        // the f64 quality: nothing else.
        assert_eq!(bytes.len(), HEADER + 1 + 9 + 1 + 2 * (1 + 8 * 8));
        assert_eq!(peek_header(&bytes), Some((Detections::KIND, 1)));
        let d = decode::<Detections>(&bytes).expect("a v1 payload decodes");
        assert_eq!((d.seq, d.stamp_us, d.tags.len()), (7, old.stamp_us, 2));
        assert_eq!(
            d.tags[0],
            TagDetection {
                tag_id: 3,
                pose,
                quality: 41.5,
                reprojection_px: 0.0,
                ambiguity: 0.0,
            }
        );
        // Re-encoded (a replay restamps), it is the current version.
        let new = encode(&d).expect("encode");
        assert_eq!(
            peek_header(&new),
            Some((Detections::KIND, Detections::VERSION))
        );
        assert_eq!(decode::<Detections>(&new), Ok(d));
        // A v1 body labelled with the current version is malformed (short),
        // and a version newer than this build's is refused.
        let mut mislabelled = bytes.clone();
        mislabelled[2] = Detections::VERSION;
        assert!(matches!(
            decode::<Detections>(&mislabelled),
            Err(DecodeError::Body(_))
        ));
        let mut newer = new.clone();
        newer[2] = Detections::VERSION + 1;
        assert_eq!(
            decode::<Detections>(&newer),
            Err(DecodeError::Version(Detections::VERSION + 1))
        );
        newer[2] = 0;
        assert_eq!(decode::<Detections>(&newer), Err(DecodeError::Version(0)));
    }

    #[test]
    fn a_type_never_versioned_writes_version_1_and_reads_no_other() {
        let bytes = encode(&subgoal()).expect("encode");
        assert_eq!(bytes[2], FORMAT_VERSION);
        assert_eq!(SubGoalMsg::VERSION, 1);
        let mut two = bytes.clone();
        two[2] = 2;
        assert_eq!(decode::<SubGoalMsg>(&two), Err(DecodeError::Version(2)));
        assert_eq!(peek_kind(&two), Some(SubGoalMsg::KIND), "any version peeks");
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
