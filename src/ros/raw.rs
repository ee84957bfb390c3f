//! Serialized messages passed through DDS untouched, for `play` and `record`.
//!
//! A bag holds each message as CDR with its 4-byte encapsulation header; DDS carries
//! the same bytes (RTPS puts the representation identifier in the same header). These
//! adapters move the payload between the two without decoding it, so play and record
//! work for every type whose schema the bag or the registry knows.

use rustdds::bytes::Bytes;
use rustdds::no_key::{Decode, DefaultDecoder, DeserializerAdapter, SerializerAdapter};
use rustdds::RepresentationIdentifier;

/// One serialized message: CDR bytes after the encapsulation header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawCdr {
    /// `true` for little-endian CDR (`00 01`), `false` for big-endian (`00 00`).
    pub little_endian: bool,
    /// The CDR body.
    pub body: Vec<u8>,
}

/// Why a serialized message cannot be passed on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RawError {
    /// Shorter than the 4-byte encapsulation header.
    #[error("serialized message of {0} bytes has no CDR encapsulation header")]
    Truncated(usize),
    /// An encapsulation other than plain CDR (e.g. XCDR2 or parameter lists).
    #[error("unsupported CDR encapsulation {0:02x}{1:02x} (expected 0000 or 0001)")]
    Encapsulation(u8, u8),
}

impl RawCdr {
    /// Splits a bag record (header + body).
    pub fn from_bag_bytes(data: &[u8]) -> Result<RawCdr, RawError> {
        if data.len() < 4 {
            return Err(RawError::Truncated(data.len()));
        }
        let little_endian = match (data[0], data[1]) {
            (0, 1) => true,
            (0, 0) => false,
            (a, b) => return Err(RawError::Encapsulation(a, b)),
        };
        Ok(RawCdr { little_endian, body: data[4..].to_vec() })
    }

    /// The bag record: encapsulation header (options zero) + body.
    pub fn to_bag_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.body.len() + 4);
        out.extend_from_slice(&[0, u8::from(self.little_endian), 0, 0]);
        out.extend_from_slice(&self.body);
        out
    }
}

/// The adapter for writers and readers of [`RawCdr`].
pub struct RawAdapter;

impl SerializerAdapter<RawCdr> for RawAdapter {
    type Error = std::io::Error;

    // The writer labels every sample with one representation; play converts nothing,
    // so it refuses big-endian records up front (see `play`).
    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    fn to_bytes(value: &RawCdr) -> Result<Bytes, Self::Error> {
        Ok(Bytes::from(value.body.clone()))
    }
}

impl DeserializerAdapter<RawCdr> for RawAdapter {
    type Error = std::io::Error;
    type Decoded = RawCdr;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &[RepresentationIdentifier::CDR_LE, RepresentationIdentifier::CDR_BE]
    }

    fn transform_decoded(decoded: RawCdr) -> RawCdr {
        decoded
    }
}

/// Copies the payload and notes its byte order.
#[derive(Clone)]
pub struct RawDecoder;

impl<'de> Decode<'de, RawCdr> for RawDecoder {
    type Error = std::io::Error;

    fn decode_bytes(self, input: &'de [u8], encoding: RepresentationIdentifier) -> Result<RawCdr, Self::Error> {
        Ok(RawCdr { little_endian: encoding == RepresentationIdentifier::CDR_LE, body: input.to_vec() })
    }
}

impl DefaultDecoder<RawCdr> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bag_records_round_trip_and_bad_headers_are_refused() {
        let r = RawCdr::from_bag_bytes(&[0, 1, 0, 0, 7, 8]).unwrap();
        assert_eq!(r, RawCdr { little_endian: true, body: vec![7, 8] });
        assert_eq!(r.to_bag_bytes(), vec![0, 1, 0, 0, 7, 8]);
        assert!(!RawCdr::from_bag_bytes(&[0, 0, 0, 0]).unwrap().little_endian);
        assert_eq!(RawCdr::from_bag_bytes(&[0, 1]), Err(RawError::Truncated(2)));
        assert_eq!(RawCdr::from_bag_bytes(&[0, 0x11, 0, 0]), Err(RawError::Encapsulation(0, 0x11)));
    }
}
