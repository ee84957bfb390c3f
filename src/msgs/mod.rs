//! The ROS 2 messages georef speaks, as serde types, and their wire form.
//!
//! Every struct mirrors its ROS 2 Jazzy definition field for field, in order: CDR is
//! positional, so the declaration order *is* the wire format. Modules are named after
//! the ROS packages. Each type implements [`RosMessage`], which carries its ROS name,
//! its DDS type name and its `.msg` definition, from which [`RosMessage::schema_text`]
//! builds the self-contained `ros2msg` schema rosbag2 stores in MCAP files.
//!
//! Standard definitions are kept as their field and constant lines (the comments of the
//! official files carry no meaning for decoders); `georef_msgs` definitions are the
//! files of the `msg/` interface package themselves.

pub mod builtin_interfaces;
pub mod diagnostic_msgs;
pub mod geometry_msgs;
pub mod georef_msgs;
pub mod pointcloud;
pub mod sensor_msgs;
pub mod std_msgs;
pub mod type_hash;
pub mod vision_msgs;
pub mod visualization_msgs;

use serde::de::DeserializeOwned;
use serde::Serialize;
use std::collections::HashSet;

/// One `.msg` definition and the definitions its fields refer to.
#[derive(Debug)]
pub struct Definition {
    /// The ROS package (`sensor_msgs`).
    pub package: &'static str,
    /// The type name within the package (`PointCloud2`).
    pub name: &'static str,
    /// The `.msg` text.
    pub text: &'static str,
    /// The definitions of every non-primitive field type, in any order.
    pub deps: &'static [&'static Definition],
}

impl Definition {
    /// `package/Type`, the form `.msg` files and rosbag2's `MSG:` lines use.
    pub fn short_name(&self) -> String {
        format!("{}/{}", self.package, self.name)
    }

    /// The complete `ros2msg` text: this definition, then each dependency (recursively,
    /// depth first, each package's dependencies sorted by name, every type once) behind
    /// an 80-`=` line and a `MSG: package/Type` line, exactly as rosbag2 concatenates
    /// the files it finds.
    pub fn full_text(&self) -> String {
        let mut seen = HashSet::new();
        let mut out = String::new();
        append_recursive(self, &mut seen, &mut out);
        out
    }
}

fn append_recursive(def: &Definition, seen: &mut HashSet<String>, out: &mut String) {
    out.push_str(def.text);
    let mut deps: Vec<&Definition> = def.deps.to_vec();
    deps.sort_by_key(|d| d.short_name());
    for dep in deps {
        if seen.insert(dep.short_name()) {
            out.push('\n');
            out.push_str(&"=".repeat(80));
            out.push_str("\nMSG: ");
            out.push_str(&dep.short_name());
            out.push('\n');
            append_recursive(dep, seen, out);
        }
    }
}

/// A ROS 2 message type: its names and definition, and serde for its CDR form.
pub trait RosMessage:
    Serialize + DeserializeOwned + Clone + std::fmt::Debug + Send + Sync + 'static
{
    /// The type's definition (and, through it, its dependencies').
    const DEFINITION: &'static Definition;

    /// The ROS 2 name, `package/msg/Type` (the MCAP schema name rosbag2 writes).
    fn ros_name() -> String {
        format!("{}/msg/{}", Self::DEFINITION.package, Self::DEFINITION.name)
    }

    /// The DDS type name ROS 2 uses on the wire, `package::msg::dds_::Type_`.
    fn dds_type_name() -> String {
        format!(
            "{}::msg::dds_::{}_",
            Self::DEFINITION.package,
            Self::DEFINITION.name
        )
    }

    /// The full `ros2msg` schema text with dependencies (see [`Definition::full_text`]).
    fn schema_text() -> String {
        Self::DEFINITION.full_text()
    }
}

/// The CDR encapsulation header for plain CDR, little endian (`CDR_LE`, options 0).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a serialized message could not be decoded or encoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Fewer than the 4 bytes of the encapsulation header.
    #[error("CDR payload of {0} bytes is shorter than its 4-byte encapsulation header")]
    TooShort(usize),
    /// An encapsulation other than plain CDR (big or little endian).
    #[error(
        "unsupported CDR encapsulation {0:#04x}{1:02x} (expected plain CDR, 0x0000 or 0x0001)"
    )]
    Encapsulation(u8, u8),
    /// The body did not match the type.
    #[error("CDR body does not decode as {type_name}: {source}")]
    Body {
        /// The ROS type expected.
        type_name: String,
        /// The decoder's complaint.
        source: cdr_encoding::Error,
    },
    /// The encoder failed (a sequence longer than u32 can count).
    #[error("CDR encoding of {type_name} failed: {source}")]
    Encode {
        /// The ROS type being encoded.
        type_name: String,
        /// The encoder's complaint.
        source: cdr_encoding::Error,
    },
}

/// Serializes a message as ROS 2 does on the wire and in bags: the 4-byte encapsulation
/// header (`CDR_LE`) followed by the little-endian CDR body.
pub fn to_cdr<M: RosMessage>(msg: &M) -> Result<Vec<u8>, CdrError> {
    let mut out = CDR_LE_HEADER.to_vec();
    cdr_encoding::to_writer::<M, byteorder::LittleEndian, _>(&mut out, msg).map_err(|source| {
        CdrError::Encode {
            type_name: M::ros_name(),
            source,
        }
    })?;
    Ok(out)
}

/// Decodes a message serialized with its encapsulation header, in either byte order.
pub fn from_cdr<M: RosMessage>(bytes: &[u8]) -> Result<M, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::TooShort(bytes.len()));
    }
    let body = &bytes[4..];
    let result = match (bytes[0], bytes[1]) {
        (0x00, 0x01) => cdr_encoding::from_bytes::<M, byteorder::LittleEndian>(body),
        (0x00, 0x00) => cdr_encoding::from_bytes::<M, byteorder::BigEndian>(body),
        (a, b) => return Err(CdrError::Encapsulation(a, b)),
    };
    result.map(|(msg, _)| msg).map_err(|source| CdrError::Body {
        type_name: M::ros_name(),
        source,
    })
}

/// serde for `uint8[]` fields: one length-prefixed block instead of one call per byte.
pub(crate) mod bytes {
    use serde::{Deserializer, Serializer};
    use std::fmt;

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    struct BytesVisitor;

    impl<'de> serde::de::Visitor<'de> for BytesVisitor {
        type Value = Vec<u8>;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a byte sequence")
        }

        fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
            Ok(v.to_vec())
        }

        fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
            Ok(v)
        }

        // Self-describing formats (JSON) hand bytes over as a list of numbers.
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<u8>, A::Error> {
            let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(1 << 20));
            while let Some(b) = seq.next_element()? {
                out.push(b);
            }
            Ok(out)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        d.deserialize_bytes(BytesVisitor)
    }
}

/// serde for fixed arrays longer than serde's 32 (`float64[36] covariance`): CDR writes
/// them, like every fixed array, as N elements without a length.
pub(crate) mod big_array {
    use serde::de::{Deserializer, Error, SeqAccess, Visitor};
    use serde::ser::{SerializeTuple, Serializer};
    use std::fmt;
    use std::marker::PhantomData;

    pub fn serialize<S: Serializer, const N: usize>(v: &[f64; N], s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(N)?;
        for x in v {
            t.serialize_element(x)?;
        }
        t.end()
    }

    struct ArrayVisitor<const N: usize>(PhantomData<[f64; N]>);

    impl<'de, const N: usize> Visitor<'de> for ArrayVisitor<N> {
        type Value = [f64; N];

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            write!(f, "an array of {N} float64")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; N], A::Error> {
            let mut out = [0.0; N];
            for (i, slot) in out.iter_mut().enumerate() {
                *slot = seq
                    .next_element()?
                    .ok_or_else(|| A::Error::invalid_length(i, &self))?;
            }
            Ok(out)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<[f64; N], D::Error> {
        d.deserialize_tuple(N, ArrayVisitor::<N>(PhantomData))
    }
}

/// Implements [`RosMessage`] (and ros2-client's marker trait, so the node can publish
/// and subscribe the type directly) for a type with the given definition static.
macro_rules! ros_message {
    ($ty:ty, $def:expr) => {
        impl $crate::msgs::RosMessage for $ty {
            const DEFINITION: &'static $crate::msgs::Definition = &$def;
        }
        impl ros2_client::Message for $ty {}
    };
}
pub(crate) use ros_message;

/// Every message definition georef speaks, dependencies included: what the type-hash
/// and schema checks walk over.
pub fn all_definitions() -> Vec<&'static Definition> {
    use crate::msgs::*;
    vec![
        &builtin_interfaces::TIME,
        &builtin_interfaces::DURATION,
        &std_msgs::HEADER,
        &std_msgs::COLOR_RGBA,
        &geometry_msgs::POINT,
        &geometry_msgs::QUATERNION,
        &geometry_msgs::POSE,
        &geometry_msgs::POSE_WITH_COVARIANCE,
        &geometry_msgs::VECTOR3,
        &sensor_msgs::POINT_FIELD,
        &sensor_msgs::POINT_CLOUD2,
        &sensor_msgs::REGION_OF_INTEREST,
        &sensor_msgs::CAMERA_INFO,
        &sensor_msgs::COMPRESSED_IMAGE,
        &vision_msgs::OBJECT_HYPOTHESIS,
        &vision_msgs::OBJECT_HYPOTHESIS_WITH_POSE,
        &vision_msgs::BOUNDING_BOX3D,
        &vision_msgs::DETECTION3D,
        &vision_msgs::DETECTION3D_ARRAY,
        &visualization_msgs::UV_COORDINATE,
        &visualization_msgs::MESH_FILE,
        &visualization_msgs::MARKER,
        &visualization_msgs::MARKER_ARRAY,
        &diagnostic_msgs::KEY_VALUE,
        &diagnostic_msgs::DIAGNOSTIC_STATUS,
        &diagnostic_msgs::DIAGNOSTIC_ARRAY,
        &georef_msgs::OBJECT_CLOUD,
        &georef_msgs::OBJECT_CLOUD_ARRAY,
        &georef_msgs::REFINEMENT_STATUS,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every field type a definition names must be among its declared dependencies
    /// (and nothing else), or `full_text` would produce a schema decoders reject.
    #[test]
    fn declared_dependencies_match_the_field_types() {
        for def in all_definitions() {
            let mut parsed: Vec<String> = field_types(def.text)
                .into_iter()
                .map(|t| {
                    if t.contains('/') {
                        t
                    } else {
                        format!("{}/{}", def.package, t)
                    }
                })
                .collect();
            parsed.sort();
            parsed.dedup();
            let mut declared: Vec<String> = def.deps.iter().map(|d| d.short_name()).collect();
            declared.sort();
            assert_eq!(parsed, declared, "dependencies of {}", def.short_name());
        }
    }

    fn field_types(text: &str) -> Vec<String> {
        const PRIMITIVES: [&str; 14] = [
            "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
            "int32", "uint32", "int64", "uint64", "string",
        ];
        text.lines()
            .map(|l| l.split('#').next().unwrap_or("").trim())
            .filter(|l| !l.is_empty())
            .filter_map(|l| l.split_whitespace().next())
            .map(|t| t.split('[').next().unwrap_or(t).to_string())
            .filter(|t| !PRIMITIVES.contains(&t.as_str()))
            .collect()
    }


    #[test]
    fn schema_text_concatenates_like_rosbag2() {
        let text = geometry_msgs::Pose::schema_text();
        let expected = format!(
            "Point position\nQuaternion orientation\n\n{eq}\nMSG: geometry_msgs/Point\n\
             float64 x\nfloat64 y\nfloat64 z\n\n{eq}\nMSG: geometry_msgs/Quaternion\n\
             float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
            eq = "=".repeat(80)
        );
        assert_eq!(text, expected);
        // Shared dependencies appear once.
        let marker = visualization_msgs::Marker::schema_text();
        assert_eq!(marker.matches("MSG: std_msgs/Header\n").count(), 1);
        assert_eq!(marker.matches("MSG: builtin_interfaces/Time\n").count(), 1);
        assert_eq!(
            sensor_msgs::PointCloud2::ros_name(),
            "sensor_msgs/msg/PointCloud2"
        );
        assert_eq!(
            sensor_msgs::PointCloud2::dds_type_name(),
            "sensor_msgs::msg::dds_::PointCloud2_"
        );
    }

    #[test]
    fn cdr_round_trip_and_bad_headers() {
        let h = std_msgs::Header {
            stamp: builtin_interfaces::Time { sec: 5, nanosec: 7 },
            frame_id: "camera".into(),
        };
        let bytes = to_cdr(&h).unwrap();
        assert_eq!(&bytes[..4], &CDR_LE_HEADER);
        // sec, nanosec, then the string length (7 incl. NUL) and its bytes.
        assert_eq!(&bytes[4..16], &[5, 0, 0, 0, 7, 0, 0, 0, 7, 0, 0, 0]);
        assert_eq!(from_cdr::<std_msgs::Header>(&bytes).unwrap(), h);
        assert!(matches!(
            from_cdr::<std_msgs::Header>(&bytes[..2]),
            Err(CdrError::TooShort(2))
        ));
        let mut bad = bytes.clone();
        bad[1] = 0x07;
        assert!(matches!(
            from_cdr::<std_msgs::Header>(&bad),
            Err(CdrError::Encapsulation(0, 7))
        ));
        assert!(matches!(
            from_cdr::<std_msgs::Header>(&bytes[..bytes.len() - 3]),
            Err(CdrError::Body { .. })
        ));
    }
}
