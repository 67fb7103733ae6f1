//! The attachment rmw_zenoh puts on every sample (a subscriber drops a
//! sample without one): 33 bytes, `i64` sequence number (LE), `i64` source
//! timestamp in ns since the epoch (LE), the byte `0x10` (the GID's length),
//! and the publisher's 16-byte GID.

/// Length of an attachment, bytes.
pub const LEN: usize = 33;
const GID_LEN: u8 = 16;

/// One sample's attachment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// The publisher's sequence number, from 1.
    pub sequence: i64,
    /// Source timestamp, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// The publisher's global id: stable for the life of the publisher.
    pub gid: [u8; 16],
}

/// An attachment that is not rmw_zenoh's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AttachmentError {
    /// Not 33 bytes.
    #[error("attachment of {0} bytes, not {LEN}")]
    Length(usize),
    /// The GID length byte is not 16.
    #[error("attachment GID length {0}, not 16")]
    GidLength(u8),
}

/// Now, in ns since the Unix epoch, as attachments and ROS stamps carry it
/// (0 for a clock before 1970, `i64::MAX` past 2262).
#[must_use]
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

impl Attachment {
    /// The attachment of a sample or request sent now.
    #[must_use]
    pub fn now(sequence: i64, gid: [u8; 16]) -> Self {
        Self {
            sequence,
            stamp_ns: now_ns(),
            gid,
        }
    }

    /// The 33 bytes.
    #[must_use]
    pub fn to_bytes(&self) -> [u8; LEN] {
        let mut out = [0u8; LEN];
        out[0..8].copy_from_slice(&self.sequence.to_le_bytes());
        out[8..16].copy_from_slice(&self.stamp_ns.to_le_bytes());
        out[16] = GID_LEN;
        out[17..33].copy_from_slice(&self.gid);
        out
    }

    /// Parse the 33 bytes.
    ///
    /// # Errors
    /// [`AttachmentError`] for a wrong length or GID length.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, AttachmentError> {
        let bytes: &[u8; LEN] = bytes
            .try_into()
            .map_err(|_| AttachmentError::Length(bytes.len()))?;
        if bytes[16] != GID_LEN {
            return Err(AttachmentError::GidLength(bytes[16]));
        }
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&bytes[0..8]);
        let mut stamp = [0u8; 8];
        stamp.copy_from_slice(&bytes[8..16]);
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&bytes[17..33]);
        Ok(Self {
            sequence: i64::from_le_bytes(seq),
            stamp_ns: i64::from_le_bytes(stamp),
            gid,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reference_attachment_round_trips() {
        // rmw_zenoh's layout (`attachment_helpers.cpp`): sequence 1, 1.7e18 ns, GID 00..0f.
        let reference = "010000000000000000002a36fe9c971710000102030405060708090a0b0c0d0e0f";
        let bytes: Vec<u8> = (0..reference.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&reference[i..i + 2], 16).expect("hex"))
            .collect();
        let a = Attachment {
            sequence: 1,
            stamp_ns: 1_700_000_000_000_000_000,
            gid: std::array::from_fn(|i| u8::try_from(i).expect("small")),
        };
        assert_eq!(a.to_bytes().to_vec(), bytes);
        assert_eq!(Attachment::from_bytes(&bytes), Ok(a));
        assert_eq!(
            Attachment::from_bytes(&bytes[..32]),
            Err(AttachmentError::Length(32))
        );
        let mut bad = bytes;
        bad[16] = 8;
        assert_eq!(
            Attachment::from_bytes(&bad),
            Err(AttachmentError::GidLength(8))
        );
    }
}
