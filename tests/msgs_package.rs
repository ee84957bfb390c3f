//! The `georef_msgs` interface package is complete and the Rust types mirror its
//! `.msg` files (field names and kinds here; order and exact types are checked by
//! decoding our CDR with the official Python readers in `bag_roundtrip`).

use georef::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray, RefinementStatus};
use georef::msgs::RosMessage;
use std::path::Path;

fn pkg() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/msg"))
}

/// (type, name) of every field line of a .msg file (constants excluded).
fn fields(text: &str) -> Vec<(String, String)> {
    text.lines()
        .map(|l| l.split('#').next().unwrap().trim())
        .filter(|l| !l.is_empty() && !l.contains('='))
        .map(|l| {
            let mut it = l.split_whitespace();
            (
                it.next().unwrap().to_string(),
                it.next().unwrap().to_string(),
            )
        })
        .collect()
}

fn check<M: RosMessage + Default>() {
    let name = M::DEFINITION.name;
    let path = pkg().join("msg").join(format!("{name}.msg"));
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(
        M::DEFINITION.text,
        text,
        "{name}: embedded definition differs from {}",
        path.display()
    );
    let value = serde_json::to_value(M::default()).unwrap();
    let obj = value.as_object().unwrap();
    let f = fields(&text);
    let mut rust: Vec<&String> = obj.keys().collect();
    let mut msg: Vec<&String> = f.iter().map(|(_, n)| n).collect();
    rust.sort();
    msg.sort();
    assert_eq!(rust, msg, "{name}: field names");
    for (ty, field) in &f {
        let v = &obj[field];
        let ok = if ty.ends_with(']') {
            v.is_array()
        } else {
            match ty.as_str() {
                "string" => v.is_string(),
                "bool" => v.is_boolean(),
                "uint8" | "uint32" | "int32" | "float64" | "float32" => v.is_number(),
                _ => v.is_object(),
            }
        };
        assert!(ok, "{name}.{field}: {ty} vs Rust {v}");
    }
}

#[test]
fn rust_types_mirror_the_msg_files() {
    check::<ObjectCloud>();
    check::<ObjectCloudArray>();
    check::<RefinementStatus>();
}

#[test]
fn package_builds_every_msg_with_its_dependencies() {
    let cmake = std::fs::read_to_string(pkg().join("CMakeLists.txt")).unwrap();
    let package = std::fs::read_to_string(pkg().join("package.xml")).unwrap();
    assert!(cmake.contains("rosidl_generate_interfaces(${PROJECT_NAME}"));
    assert!(package.contains("<member_of_group>rosidl_interface_packages</member_of_group>"));
    let mut files: Vec<String> = std::fs::read_dir(pkg().join("msg"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    assert_eq!(
        files,
        [
            "ObjectCloud.msg",
            "ObjectCloudArray.msg",
            "RefinementStatus.msg"
        ]
    );
    for f in &files {
        assert!(
            cmake.contains(&format!("\"msg/{f}\"")),
            "{f} not in CMakeLists.txt"
        );
        let text = std::fs::read_to_string(pkg().join("msg").join(f)).unwrap();
        for (ty, _) in fields(&text) {
            if let Some((dep, _)) = ty.split_once('/') {
                assert!(
                    package.contains(&format!("<depend>{dep}</depend>")),
                    "{f}: {dep} missing from package.xml"
                );
                assert!(
                    cmake.contains(&format!("find_package({dep} REQUIRED)")),
                    "{f}: {dep} not found in CMakeLists.txt"
                );
            }
        }
    }
}
