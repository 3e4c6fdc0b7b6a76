//! The envelope every dropj sample carries in its Zenoh attachment: a magic, the protocol
//! version and a per-publisher sequence number. Payloads stay pure ROS 2 CDR (so recordings are
//! plain ROS 2 bags); the envelope lets a receiver detect version skew (and say which side to
//! upgrade) and count lost messages per topic.
//!
//! Layout (12 bytes, little endian): `b"DJ"`, `u16` protocol version, `u64` sequence number.

/// The protocol version this build speaks. Bump it on any change to a message layout or topic.
pub const PROTOCOL_VERSION: u16 = 1;

const MAGIC: [u8; 2] = *b"DJ";
/// Size of an encoded envelope in bytes.
pub const ENVELOPE_LEN: usize = 12;

/// What the attachment of a sample says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Envelope {
    /// Protocol version of the sender.
    pub version: u16,
    /// Per-publisher sequence number, starting at 0 and increasing by 1 per sample.
    pub seq: u64,
}

/// Why an attachment is not an acceptable envelope.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnvelopeError {
    /// No attachment, or one that is not a dropj envelope.
    #[error(
        "sample has no dropj envelope (attachment of {len} bytes); is the sender a dropj process?"
    )]
    Missing {
        /// Attachment length (0 when absent).
        len: usize,
    },
    /// The sender speaks another protocol version.
    #[error("{}", version_advice(*.ours, *.theirs))]
    VersionMismatch {
        /// Our version.
        ours: u16,
        /// The sender's version.
        theirs: u16,
    },
}

fn version_advice(ours: u16, theirs: u16) -> String {
    if theirs > ours {
        format!(
            "sender speaks dropj protocol v{theirs}, this process v{ours}: upgrade this process (the receiver)"
        )
    } else {
        format!("sender speaks dropj protocol v{theirs}, this process v{ours}: upgrade the sender")
    }
}

impl Envelope {
    /// An envelope of this build's version.
    pub fn new(seq: u64) -> Self {
        Envelope {
            version: PROTOCOL_VERSION,
            seq,
        }
    }

    /// The 12 attachment bytes.
    pub fn to_bytes(self) -> [u8; ENVELOPE_LEN] {
        let mut out = [0u8; ENVELOPE_LEN];
        out[..2].copy_from_slice(&MAGIC);
        out[2..4].copy_from_slice(&self.version.to_le_bytes());
        out[4..].copy_from_slice(&self.seq.to_le_bytes());
        out
    }

    /// Parses an attachment without checking the version.
    pub fn parse(bytes: &[u8]) -> Result<Self, EnvelopeError> {
        if bytes.len() != ENVELOPE_LEN || bytes[..2] != MAGIC {
            return Err(EnvelopeError::Missing { len: bytes.len() });
        }
        let version = u16::from_le_bytes([bytes[2], bytes[3]]);
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&bytes[4..]);
        Ok(Envelope {
            version,
            seq: u64::from_le_bytes(seq),
        })
    }

    /// Parses an attachment and demands this build's protocol version.
    pub fn parse_checked(bytes: &[u8]) -> Result<Self, EnvelopeError> {
        let env = Self::parse(bytes)?;
        if env.version != PROTOCOL_VERSION {
            return Err(EnvelopeError::VersionMismatch {
                ours: PROTOCOL_VERSION,
                theirs: env.version,
            });
        }
        Ok(env)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_mismatch_names_the_side_to_upgrade() {
        let e = Envelope::new(42);
        assert_eq!(Envelope::parse_checked(&e.to_bytes()), Ok(e));
        let newer = Envelope {
            version: PROTOCOL_VERSION + 1,
            seq: 0,
        }
        .to_bytes();
        let err = Envelope::parse_checked(&newer).expect_err("newer version accepted");
        assert!(err.to_string().contains("upgrade this process"), "{err}");
        let older = Envelope { version: 0, seq: 0 }.to_bytes();
        let err = Envelope::parse_checked(&older).expect_err("older version accepted");
        assert!(err.to_string().contains("upgrade the sender"), "{err}");
        assert!(matches!(
            Envelope::parse(b"xx"),
            Err(EnvelopeError::Missing { len: 2 })
        ));
    }
}
