//! The one encoding of dropj: CDR (OMG XCDR1, little endian) with the 4-byte encapsulation
//! header `00 01 00 00`, byte for byte what ROS 2 (Fast-CDR, rosbags) writes for the same message.
//! Call sites never name the codec: they call [`encode`] and [`decode`].

use crate::Message;
use byteorder::LittleEndian;

/// Encapsulation header of CDR little endian (`CDR_LE`), as ROS 2 writes it.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a message could not be encoded (only for values serde cannot express in CDR).
#[derive(Debug, thiserror::Error)]
#[error("cannot encode {type_name} as CDR: {reason}")]
pub struct EncodeError {
    /// The message type.
    pub type_name: &'static str,
    /// What the serializer said.
    pub reason: String,
}

/// Why bytes are not a valid message of the expected type.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    /// Fewer than 4 bytes: not even an encapsulation header.
    #[error("{type_name}: {len} bytes is too short for a CDR encapsulation header")]
    TooShort {
        /// The expected type.
        type_name: &'static str,
        /// Bytes received.
        len: usize,
    },
    /// The encapsulation header is not CDR little endian.
    #[error(
        "{type_name}: encapsulation header {header:02x?} is not CDR little endian (00 01 00 00)"
    )]
    BadHeader {
        /// The expected type.
        type_name: &'static str,
        /// The first four bytes.
        header: [u8; 4],
    },
    /// The body does not deserialize as the expected type.
    #[error("{type_name}: body is not a valid CDR message: {reason}")]
    Body {
        /// The expected type.
        type_name: &'static str,
        /// What the deserializer said.
        reason: String,
    },
    /// Bytes remain after the message (beyond alignment padding).
    #[error("{type_name}: {extra} unexpected trailing bytes after the message")]
    TrailingBytes {
        /// The expected type.
        type_name: &'static str,
        /// How many bytes were left over.
        extra: usize,
    },
}

/// Encodes `msg` as CDR little endian with its encapsulation header.
pub fn encode<M: Message>(msg: &M) -> Result<Vec<u8>, EncodeError> {
    let body = cdr_encoding::to_vec::<M, LittleEndian>(msg).map_err(|e| EncodeError {
        type_name: M::TYPE_NAME,
        reason: e.to_string(),
    })?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decodes bytes produced by [`encode`] (or by any ROS 2 CDR serializer) into `M`.
///
/// Strict: the header must be CDR little endian, the body must hold exactly one `M`, and at most
/// 3 zero bytes of alignment padding may follow it (ROS 2 serializers pad to 4 bytes).
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let type_name = M::TYPE_NAME;
    if bytes.len() < 4 {
        return Err(DecodeError::TooShort {
            type_name,
            len: bytes.len(),
        });
    }
    let header = [bytes[0], bytes[1], bytes[2], bytes[3]];
    // The last two bytes are "options"; XCDR1 writers put the padding count there. Accept any.
    if header[0] != 0x00 || header[1] != 0x01 {
        return Err(DecodeError::BadHeader { type_name, header });
    }
    let body = &bytes[4..];
    // The deserializer may panic on adversarial input in some serde paths; keep the promise
    // that decoding never panics.
    let res = std::panic::catch_unwind(|| cdr_encoding::from_bytes::<M, LittleEndian>(body));
    let (msg, used) = match res {
        Ok(Ok(v)) => v,
        Ok(Err(e)) => {
            return Err(DecodeError::Body {
                type_name,
                reason: e.to_string(),
            });
        }
        Err(_) => {
            return Err(DecodeError::Body {
                type_name,
                reason: "deserializer panicked".into(),
            });
        }
    };
    let rest = &body[used.min(body.len())..];
    if rest.len() > 3 || rest.iter().any(|&b| b != 0) {
        return Err(DecodeError::TrailingBytes {
            type_name,
            extra: rest.len(),
        });
    }
    Ok(msg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::CarAction;

    #[test]
    fn round_trip_car_action() {
        let a = CarAction {
            steer: -1.0,
            gas: 1.0,
            brake: 0.8,
        };
        let bytes = encode(&a).expect("encode");
        assert_eq!(&bytes[..4], &CDR_LE_HEADER);
        assert_eq!(decode::<CarAction>(&bytes), Ok(a));
    }

    #[test]
    fn short_bad_header_and_trailing_bytes_are_typed_errors() {
        assert!(matches!(
            decode::<CarAction>(&[0, 1]),
            Err(DecodeError::TooShort { .. })
        ));
        let mut bytes = encode(&CarAction {
            steer: 0.0,
            gas: 0.0,
            brake: 0.0,
        })
        .expect("encode");
        bytes[1] = 0x00; // CDR big endian
        assert!(matches!(
            decode::<CarAction>(&bytes),
            Err(DecodeError::BadHeader { .. })
        ));
        let mut bytes = encode(&CarAction {
            steer: 0.0,
            gas: 0.0,
            brake: 0.0,
        })
        .expect("encode");
        bytes.extend_from_slice(&[1, 2, 3, 4, 5]);
        assert!(matches!(
            decode::<CarAction>(&bytes),
            Err(DecodeError::TrailingBytes { .. })
        ));
        let bytes = encode(&CarAction {
            steer: 0.0,
            gas: 0.0,
            brake: 0.0,
        })
        .expect("encode");
        assert!(matches!(
            decode::<CarAction>(&bytes[..9]),
            Err(DecodeError::Body { .. })
        ));
    }
}
