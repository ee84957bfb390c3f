//! Reading vertex positions from PLY files (ascii, binary little and big endian).
//!
//! Parsing is done by the `ply-rs-bw` crate; this module adds what it leaves to the
//! caller: the vertex element and its `x y z` properties must exist and be `float` or
//! `double`, and the element counts the header declares are checked against the bytes
//! that follow it before anything is allocated from them.

use nalgebra::Point3;
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{Encoding, ElementDef, Header, Property, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType};
use std::io::Cursor;
use std::path::{Path, PathBuf};

/// Files larger than this are refused before being read: a PLY point set we load
/// (priors, object models) is at most a few MB.
pub const MAX_FILE_BYTES: u64 = 256 << 20;

/// Why a PLY file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is larger than [`MAX_FILE_BYTES`].
    #[error("{bytes} bytes is larger than the {max} bytes accepted for a PLY point set")]
    TooLarge {
        /// The file's length.
        bytes: u64,
        /// The limit.
        max: u64,
    },
    /// The header is not a valid PLY header.
    #[error("bad PLY header: {0}")]
    Header(String),
    /// The header is valid PLY but does not describe vertex positions we can read.
    #[error("unsupported PLY layout: {0}")]
    Layout(String),
    /// The header declares more data than the file holds.
    #[error("truncated PLY file: the header declares {declared} but only {available} bytes follow it")]
    Truncated {
        /// What the header declares, in words (elements and their minimum size).
        declared: String,
        /// Bytes present after `end_header`.
        available: usize,
    },
    /// The data after the header does not match it.
    #[error("bad PLY data: {0}")]
    Payload(String),
}

/// Reads the vertex positions (`x y z`) of a PLY file, in file order.
pub fn read_vertices(path: &Path) -> Result<Vec<Point3<f64>>, PlyError> {
    let io = |source| PlyError::Io { path: path.to_path_buf(), source };
    let bytes = std::fs::metadata(path).map_err(io)?.len();
    if bytes > MAX_FILE_BYTES {
        return Err(PlyError::TooLarge { bytes, max: MAX_FILE_BYTES });
    }
    let data = std::fs::read(path).map_err(io)?;
    parse_vertices(&data)
}

/// Parses the vertex positions (`x y z`) of a PLY file held in memory, in file order.
///
/// Other vertex properties (normals, colours, any scalar or list type) are skipped,
/// and so are elements declared before the vertices; elements after them (faces) are
/// not read, but their declared sizes must still fit in the file.
pub fn parse_vertices(data: &[u8]) -> Result<Vec<Point3<f64>>, PlyError> {
    if !data.starts_with(b"ply") {
        return Err(PlyError::Header("the file does not start with the magic line \"ply\"".into()));
    }
    let mut reader = Reader::new(Cursor::new(data));
    let skip_parser = Parser::<Ignored>::new();
    let header = skip_parser
        .read_header(&mut reader)
        .map_err(|e| PlyError::Header(e.to_string()))?;
    let body_start = usize::try_from(reader.get_ref().position()).unwrap_or(data.len());
    let available = data.len().saturating_sub(body_start);

    let vertex = header
        .elements
        .get("vertex")
        .ok_or_else(|| PlyError::Layout("no \"vertex\" element".into()))?;
    for axis in ["x", "y", "z"] {
        match vertex.properties.get(axis).map(|p| &p.data_type) {
            Some(PropertyType::Scalar(ScalarType::Float | ScalarType::Double)) => {}
            Some(other) => {
                return Err(PlyError::Layout(format!(
                    "vertex property {axis} is {other:?}; expected float or double"
                )))
            }
            None => return Err(PlyError::Layout(format!("the vertex element has no property {axis}"))),
        }
    }
    check_declared_sizes(&header, available)?;

    let vertex_parser = Parser::<Xyz>::new();
    for (name, element) in &header.elements {
        if name == "vertex" {
            let points = vertex_parser
                .read_payload_for_element(&mut reader, element, &header)
                .map_err(|e| PlyError::Payload(e.to_string()))?;
            return Ok(points.into_iter().map(|p| Point3::new(p.xyz[0], p.xyz[1], p.xyz[2])).collect());
        }
        skip_parser
            .read_payload_for_element(&mut reader, element, &header)
            .map_err(|e| PlyError::Payload(format!("element {name:?}: {e}")))?;
    }
    // Not reached: the header lookup above found the vertex element.
    Err(PlyError::Layout("no \"vertex\" element".into()))
}

/// Refuses a header whose element counts cannot fit in the bytes that follow it.
///
/// Each element's minimum size is exact for scalar properties; a list counts only its
/// length prefix (it may be empty). In ascii every value takes at least one character
/// and one separator.
fn check_declared_sizes(header: &Header, available: usize) -> Result<(), PlyError> {
    let mut needed: u128 = 0;
    let mut words = Vec::new();
    for (name, element) in &header.elements {
        let per_element = min_element_bytes(element, &header.encoding) as u128;
        needed += per_element * element.count as u128;
        words.push(format!("{} {name} (at least {per_element} bytes each)", element.count));
    }
    if needed > available as u128 {
        return Err(PlyError::Truncated { declared: words.join(", "), available });
    }
    Ok(())
}

fn min_element_bytes(element: &ElementDef, encoding: &Encoding) -> usize {
    element
        .properties
        .values()
        .map(|p| match (encoding, &p.data_type) {
            (Encoding::Ascii, _) => 2,
            (_, PropertyType::Scalar(t)) => scalar_bytes(t),
            (_, PropertyType::List(count, _)) => scalar_bytes(count),
        })
        .sum()
}

fn scalar_bytes(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// A vertex as we keep it: only its position.
struct Xyz {
    xyz: [f64; 3],
}

impl PropertyAccess for Xyz {
    fn new() -> Self {
        Xyz { xyz: [f64::NAN; 3] }
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let value = match property {
            Property::Float(v) => f64::from(v),
            Property::Double(v) => v,
            _ => return PropertyAccessResult::Ignored,
        };
        let slot = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        self.xyz[slot] = value;
        PropertyAccessResult::Set
    }
}

/// An element we read past without keeping anything.
struct Ignored;

impl PropertyAccess for Ignored {
    fn new() -> Self {
        Ignored
    }
}
