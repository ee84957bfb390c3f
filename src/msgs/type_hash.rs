//! RIHS01 type hashes (REP 2011), computed from the `.msg` definitions.
//!
//! ROS 2 Jazzy identifies a message type by the SHA-256 of its *type description*: the
//! type's fields and, sorted by name, every type they refer to, written as JSON in
//! exactly the layout of `rosidl_generator_type_description` (default values left
//! out). rmw implementations announce it in each endpoint's discovery `USER_DATA` as
//! `typehash=RIHS01_<hex>;`, and `ros2 topic info -v` prints it. Computing it here from
//! [`Definition`] (rather than keeping a table) means a change to a `.msg` file changes
//! its hash; `tests/ros2_type_hash.rs` checks the results against the hashes rosidl
//! generates for the same packages.

use crate::msgs::Definition;
use std::collections::BTreeMap;

/// The prefix of a version-1 hash string.
pub const RIHS01_PREFIX: &str = "RIHS01_";

/// Why a definition has no type description.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TypeHashError {
    /// A field line that is not `type name [default]`.
    #[error("{type_name}: cannot parse the field line {line:?}")]
    Line {
        /// `package/Type` of the definition.
        type_name: String,
        /// The line as written.
        line: String,
    },
    /// A field type that is neither a primitive nor one of the declared dependencies.
    #[error("{type_name}: field type {field_type:?} is not among the definition's dependencies")]
    UnknownType {
        /// `package/Type` of the definition.
        type_name: String,
        /// The field type as written.
        field_type: String,
    },
}

/// `type_description_interfaces/msg/FieldType` ids of the primitive `.msg` types (as
/// rosidl maps them to IDL first: `char` is `uint8`, `byte` is `octet`).
fn primitive_id(name: &str) -> Option<u8> {
    Some(match name {
        "int8" => 2,
        "uint8" | "char" => 3,
        "int16" => 4,
        "uint16" => 5,
        "int32" => 6,
        "uint32" => 7,
        "int64" => 8,
        "uint64" => 9,
        "float32" => 10,
        "float64" => 11,
        "bool" => 15,
        "byte" => 16,
        "string" => 17,
        "wstring" => 18,
        _ => return None,
    })
}

const NESTED_TYPE: u8 = 1;
const BOUNDED_STRING: u8 = 21;
const BOUNDED_WSTRING: u8 = 22;
/// Offsets FieldType adds to an element type's id for a fixed array, a bounded and an
/// unbounded sequence.
const ARRAY_OFFSET: u8 = 48;
const BOUNDED_SEQUENCE_OFFSET: u8 = 96;
const UNBOUNDED_SEQUENCE_OFFSET: u8 = 144;

/// One field of a type description.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Field {
    name: String,
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: String,
}

/// `package/msg/Type`, the name type descriptions use.
fn interface_name(def: &Definition) -> String {
    format!("{}/msg/{}", def.package, def.name)
}

/// Splits `T[...]` into `T` and its array kind: (offset, capacity).
fn split_array(t: &str) -> Option<(&str, u8, u64)> {
    let Some(open) = t.find('[') else { return Some((t, 0, 0)) };
    let inner = t[open + 1..].strip_suffix(']')?;
    let base = &t[..open];
    if inner.is_empty() {
        Some((base, UNBOUNDED_SEQUENCE_OFFSET, 0))
    } else if let Some(n) = inner.strip_prefix("<=") {
        Some((base, BOUNDED_SEQUENCE_OFFSET, n.parse().ok()?))
    } else {
        Some((base, ARRAY_OFFSET, inner.parse().ok()?))
    }
}

/// The dependency a field type names: `pkg/Type` exactly, a bare `Type` in the
/// definition's own package first (then any package, which is how `.msg` files may
/// write `Header`).
fn resolve<'a>(def: &'a Definition, t: &str) -> Option<&'a Definition> {
    match t.split_once('/') {
        Some((pkg, name)) => def.deps.iter().copied().find(|d| d.package == pkg && d.name == name),
        None => def
            .deps
            .iter()
            .copied()
            .find(|d| d.package == def.package && d.name == t)
            .or_else(|| def.deps.iter().copied().find(|d| d.name == t)),
    }
}

/// The fields of a definition (constants are not part of a type description).
fn fields(def: &Definition) -> Result<Vec<Field>, TypeHashError> {
    let mut out = Vec::new();
    for raw in def.text.lines() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let bad = || TypeHashError::Line { type_name: def.short_name(), line: raw.to_string() };
        let mut words = line.split_whitespace();
        let (Some(ty), Some(name)) = (words.next(), words.next()) else { return Err(bad()) };
        if name.contains('=') || words.next().is_some_and(|w| w.starts_with('=')) {
            continue; // a constant: `uint8 OK = 0` or `uint8 OK=0`
        }
        let (base, offset, capacity) = split_array(ty).ok_or_else(bad)?;
        let (element_id, string_capacity, nested_type_name) = if let Some(n) = base.strip_prefix("string<=") {
            (BOUNDED_STRING, n.parse().map_err(|_| bad())?, String::new())
        } else if let Some(n) = base.strip_prefix("wstring<=") {
            (BOUNDED_WSTRING, n.parse().map_err(|_| bad())?, String::new())
        } else if let Some(id) = primitive_id(base) {
            (id, 0, String::new())
        } else {
            let dep = resolve(def, base)
                .ok_or_else(|| TypeHashError::UnknownType { type_name: def.short_name(), field_type: base.to_string() })?;
            (NESTED_TYPE, 0, interface_name(dep))
        };
        out.push(Field { name: name.to_string(), type_id: element_id + offset, capacity, string_capacity, nested_type_name });
    }
    if out.is_empty() {
        // rosidl gives an empty message this placeholder member (IDL structs cannot be empty).
        out.push(Field {
            name: "structure_needs_at_least_one_member".into(),
            type_id: 3,
            capacity: 0,
            string_capacity: 0,
            nested_type_name: String::new(),
        });
    }
    Ok(out)
}

/// A JSON string as Python's `json.dumps(ensure_ascii=True)` writes it.
fn json_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_ascii() && !c.is_ascii_control() => out.push(c),
            c => {
                let mut units = [0u16; 2];
                for u in c.encode_utf16(&mut units) {
                    out.push_str(&format!("\\u{u:04x}"));
                }
            }
        }
    }
    out.push('"');
    out
}

/// One `IndividualTypeDescription` in rosidl's hashed JSON layout.
fn individual_json(def: &Definition) -> Result<String, TypeHashError> {
    let fields: Vec<String> = fields(def)?
        .iter()
        .map(|f| {
            format!(
                "{{\"name\": {}, \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": {}}}}}",
                json_string(&f.name),
                f.type_id,
                f.capacity,
                f.string_capacity,
                json_string(&f.nested_type_name)
            )
        })
        .collect();
    Ok(format!("{{\"type_name\": {}, \"fields\": [{}]}}", json_string(&interface_name(def)), fields.join(", ")))
}

fn collect_referenced(def: &'static Definition, into: &mut BTreeMap<String, &'static Definition>) {
    for dep in def.deps {
        if into.insert(interface_name(dep), dep).is_none() {
            collect_referenced(dep, into);
        }
    }
}

/// The text rosidl hashes: the type description and its referenced types (sorted by
/// name), without default values, `json.dumps` with `", "` and `": "` separators.
pub fn hashed_description(def: &'static Definition) -> Result<String, TypeHashError> {
    let mut referenced = BTreeMap::new();
    collect_referenced(def, &mut referenced);
    referenced.remove(&interface_name(def));
    let refs: Vec<String> = referenced.values().map(|d| individual_json(d)).collect::<Result<_, _>>()?;
    Ok(format!(
        "{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}",
        individual_json(def)?,
        refs.join(", ")
    ))
}

/// The RIHS01 hash string of a definition, `RIHS01_` and 64 lowercase hex digits.
pub fn rihs01(def: &'static Definition) -> Result<String, TypeHashError> {
    use sha2::Digest as _;
    let digest = sha2::Sha256::digest(hashed_description(def)?.as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    Ok(format!("{RIHS01_PREFIX}{hex}"))
}

/// The hash in an endpoint's discovery `USER_DATA` (`…typehash=RIHS01_…;…`), as
/// rmw_dds_common writes it; `None` for peers that send none (pre-Jazzy, RustDDS).
pub fn from_user_data(user_data: &[u8]) -> Option<&str> {
    let text = std::str::from_utf8(user_data).ok()?;
    text.split(';').find_map(|kv| kv.trim().strip_prefix("typehash=")).filter(|h| h.starts_with(RIHS01_PREFIX))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{builtin_interfaces, std_msgs};

    #[test]
    fn header_description_has_rosidls_layout() {
        let text = hashed_description(&std_msgs::HEADER).unwrap();
        assert_eq!(
            text,
            "{\"type_description\": {\"type_name\": \"std_msgs/msg/Header\", \"fields\": [\
             {\"name\": \"stamp\", \"type\": {\"type_id\": 1, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"builtin_interfaces/msg/Time\"}}, \
             {\"name\": \"frame_id\", \"type\": {\"type_id\": 17, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"\"}}]}, \
             \"referenced_type_descriptions\": [{\"type_name\": \"builtin_interfaces/msg/Time\", \"fields\": [\
             {\"name\": \"sec\", \"type\": {\"type_id\": 6, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"\"}}, \
             {\"name\": \"nanosec\", \"type\": {\"type_id\": 7, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"\"}}]}]}"
        );
        assert!(rihs01(&builtin_interfaces::TIME).unwrap().starts_with(RIHS01_PREFIX));
        assert_eq!(rihs01(&std_msgs::HEADER).unwrap().len(), 7 + 64);
    }

    static ARRAYS: Definition = Definition {
        package: "p",
        name: "A",
        text: "# comment\nuint8 K = 3\nfloat64[9] k\nint32[<=4] b # trailing\nstring<=8[] s\nchar c\nchar d 4\n",
        deps: &[],
    };
    static EMPTY: Definition = Definition { package: "p", name: "E", text: "# nothing\n", deps: &[] };
    static BAD: Definition = Definition { package: "p", name: "B", text: "Nope n\n", deps: &[] };

    #[test]
    fn arrays_strings_constants_and_errors() {
        let f = fields(&ARRAYS).unwrap();
        let ids: Vec<(u8, u64, u64)> = f.iter().map(|f| (f.type_id, f.capacity, f.string_capacity)).collect();
        assert_eq!(ids, vec![(11 + 48, 9, 0), (6 + 96, 4, 0), (21 + 144, 0, 8), (3, 0, 0), (3, 0, 0)]);
        assert_eq!(fields(&EMPTY).unwrap()[0].name, "structure_needs_at_least_one_member");
        assert!(matches!(rihs01(&BAD), Err(TypeHashError::UnknownType { .. })));
    }

    #[test]
    fn user_data_hash_is_found() {
        let h = "RIHS01_".to_string() + &"ab".repeat(32);
        assert_eq!(from_user_data(format!("typehash={h};").as_bytes()), Some(h.as_str()));
        assert_eq!(from_user_data(format!("enclave=/;typehash={h};").as_bytes()), Some(h.as_str()));
        assert_eq!(from_user_data(b""), None);
        assert_eq!(from_user_data(b"typehash=RIHS00_x;"), None);
        assert_eq!(from_user_data(&[0xff, 0xfe]), None);
    }
}
