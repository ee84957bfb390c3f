//! Length fields checked before the `mcap` crate parses a record.
//!
//! `mcap::parse_record` reserves a string's declared length before reading its bytes,
//! so a 40-byte record that claims a 4 GiB topic name allocates 4 GiB: an abort on a
//! robot computer with little memory or without overcommit (found by `cargo fuzz run
//! mcap`, kept in `fuzz/artifacts/mcap/`). It also slices an attachment's CRC without
//! checking that four bytes are left, which panics. So every string of every record
//! type, and the attachment's tail, is checked against the bytes the record holds
//! first; arrays and maps are read element by element there and need no check.

use super::BagError;
use mcap::records::op;

/// Where a walk over a record's fields stands.
struct Fields<'a> {
    opcode: u8,
    data: &'a [u8],
    pos: usize,
}

/// `Ok(true)`: the field fits and the walk goes on. `Ok(false)`: the record is too short
/// for the field's own length prefix or fixed bytes, which `mcap` reports by itself
/// without allocating; the walk stops.
type Step = Result<bool, BagError>;

impl Fields<'_> {
    fn left(&self) -> usize {
        self.data.len() - self.pos
    }

    fn fixed(&mut self, n: usize) -> bool {
        if self.left() < n {
            return false;
        }
        self.pos += n;
        true
    }

    fn u32(&mut self) -> Option<u32> {
        let b = self.data.get(self.pos..self.pos + 4)?;
        self.pos += 4;
        Some(u32::from_le_bytes(b.try_into().expect("4 bytes")))
    }

    fn too_long(&self, what: &'static str, len: u64) -> BagError {
        BagError::RecordLength { opcode: self.opcode, what, len, available: self.left() as u64 }
    }

    /// A string: u32 length, then the bytes.
    fn string(&mut self, what: &'static str) -> Step {
        let Some(len) = self.u32() else { return Ok(false) };
        if len as usize > self.left() {
            return Err(self.too_long(what, len.into()));
        }
        self.pos += len as usize;
        Ok(true)
    }

    /// A map of strings: u32 byte length, then key/value strings until that many bytes
    /// are read (`mcap` reads them against the record, not the map, so that is the bound).
    fn string_map(&mut self, what: &'static str) -> Step {
        let Some(byte_len) = self.u32() else { return Ok(false) };
        let start = self.pos;
        // Each string takes at least its 4-byte prefix, so this ends.
        while self.pos - start < byte_len as usize {
            if !self.string(what)? || !self.string(what)? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// A map of fixed-size integers (`entry` bytes each): u32 byte length, then entries
    /// until at least that many bytes are read.
    fn int_map(&mut self, entry: usize) -> bool {
        let Some(byte_len) = self.u32() else { return false };
        let entries = (byte_len as usize).div_ceil(entry);
        entries.checked_mul(entry).is_some_and(|n| self.fixed(n))
    }
}

/// Checks the length fields of one record (its body, after opcode and length) that
/// `mcap::parse_record` would trust.
pub(crate) fn check(opcode: u8, data: &[u8]) -> Result<(), BagError> {
    let mut f = Fields { opcode, data, pos: 0 };
    // Each arm walks the record's fields in order and stops at the first that does not fit.
    let _walked: bool = match opcode {
        op::HEADER => f.string("profile")? && f.string("library")?,
        op::SCHEMA => f.fixed(2) && f.string("schema name")? && f.string("schema encoding")?,
        op::CHANNEL => {
            f.fixed(4) && f.string("topic")? && f.string("message encoding")? && f.string_map("channel metadata")?
        }
        op::CHUNK => f.fixed(28) && f.string("compression")?,
        op::CHUNK_INDEX => f.fixed(32) && f.int_map(10) && f.fixed(8) && f.string("compression")?,
        op::ATTACHMENT => {
            let walked = f.fixed(16) && f.string("attachment name")? && f.string("media type")?;
            if walked && f.fixed(8) && f.left() < 4 {
                return Err(f.too_long("attachment CRC", 4));
            }
            walked
        }
        op::ATTACHMENT_INDEX => f.fixed(40) && f.string("attachment name")? && f.string("media type")?,
        op::METADATA => f.string("metadata name")? && f.string_map("metadata")?,
        op::METADATA_INDEX => f.fixed(16) && f.string("metadata name")?,
        _ => true,
    };
    Ok(())
}

/// `mcap::parse_record`, after [`check`].
pub(crate) fn parse_record(opcode: u8, data: &[u8]) -> Result<mcap::records::Record<'_>, BagError> {
    check(opcode, data)?;
    Ok(mcap::parse_record(opcode, data)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn a_string_longer_than_its_record_is_refused_before_parsing() {
        // Chunk header: three u64 and a CRC, then a compression name claiming 4 GiB.
        let mut chunk = vec![0u8; 28];
        chunk.extend_from_slice(&u32::MAX.to_le_bytes());
        chunk.extend_from_slice(b"zstd");
        let e = parse_record(op::CHUNK, &chunk).unwrap_err();
        assert!(e.to_string().contains("compression of 4294967295 bytes"), "{e}");

        // A channel whose metadata value claims more than is left.
        let mut channel = vec![1, 0, 1, 0];
        channel.extend(string(b"/t"));
        channel.extend(string(b"cdr"));
        let mut map = string(b"k");
        map.extend_from_slice(&1000u32.to_le_bytes());
        channel.extend_from_slice(&(map.len() as u32 + 1000).to_le_bytes());
        channel.extend(map);
        let e = parse_record(op::CHANNEL, &channel).unwrap_err();
        assert!(e.to_string().contains("channel metadata of 1000 bytes"), "{e}");
    }

    #[test]
    fn an_attachment_without_room_for_its_crc_is_refused_not_a_panic() {
        let mut a = vec![0u8; 16];
        a.extend(string(b"calib"));
        a.extend(string(b"text/plain"));
        a.extend_from_slice(&0u64.to_le_bytes());
        a.extend_from_slice(&[0, 0]);
        let e = parse_record(op::ATTACHMENT, &a).unwrap_err();
        assert!(e.to_string().contains("attachment CRC"), "{e}");
        a.extend_from_slice(&[0, 0]);
        assert!(check(op::ATTACHMENT, &a).is_ok());
    }

    #[test]
    fn well_formed_and_merely_short_records_pass_to_mcap() {
        let mut schema = vec![1, 0];
        schema.extend(string(b"pkg/msg/T"));
        schema.extend(string(b"ros2msg"));
        schema.extend(string(b"int32 x"));
        assert!(matches!(parse_record(op::SCHEMA, &schema), Ok(mcap::records::Record::Schema { .. })));
        // Too short for the fixed fields: mcap's own error, no allocation either way.
        assert!(check(op::CHUNK, &[0; 10]).is_ok());
        assert!(matches!(parse_record(op::CHUNK, &[0; 10]), Err(BagError::Mcap(_))));
    }
}
