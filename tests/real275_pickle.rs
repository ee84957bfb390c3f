//! The pickle reader on label-like pickles written by Python + numpy in every protocol
//! (2, 3, 4) and both numpy module spellings (1.x `numpy.core`, 2.x `numpy._core`).
//! The files and their expected values come from `tests/python/real275_make_pickles.py`.

use georef::real275::label::parse_label;
use georef::real275::pickle::{self, ArrayData, PickleError, Value};
use serde_json::Value as Json;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/real275");
const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/real275_mini/REAL/real_test");

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-12 * a.abs().max(b.abs())
}

/// Compares a decoded value with the JSON description the generator wrote.
fn check(v: &Value, j: &Json, path: &str) {
    let fail = || panic!("{path}: decoded {v:?}, expected {j}");
    match (v, j) {
        (Value::None, Json::Null) => {}
        (Value::Bool(a), Json::Bool(b)) if a == b => {}
        (Value::Int(a), Json::Number(n)) if n.as_i64() == Some(*a) => {}
        (Value::Float(a), Json::Number(n)) if close(*a, n.as_f64().unwrap()) => {}
        (Value::Str(a), Json::String(b)) if a == b => {}
        (_, Json::Object(o)) => {
            let tag = ["bytes", "list", "tuple", "dict", "ndarray"].into_iter().find(|t| o.contains_key(*t)).unwrap();
            let body = &o[tag];
            match (tag, v) {
                ("bytes", Value::Bytes(b)) => {
                    let want: Vec<u8> = body.as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as u8).collect();
                    assert_eq!(b, &want, "{path}");
                }
                ("list", Value::List(items)) | ("tuple", Value::Tuple(items)) => {
                    let want = body.as_array().unwrap();
                    assert_eq!(items.len(), want.len(), "{path}");
                    for (i, (a, b)) in items.iter().zip(want).enumerate() {
                        check(a, b, &format!("{path}[{i}]"));
                    }
                }
                ("dict", Value::Dict(items)) => {
                    let want = body.as_array().unwrap();
                    assert_eq!(items.len(), want.len(), "{path}");
                    for ((k, x), pair) in items.iter().zip(want) {
                        check(k, &pair[0], &format!("{path} key"));
                        check(x, &pair[1], &format!("{path}.{}", pair[0]));
                    }
                }
                ("ndarray", Value::Array(a)) => {
                    let shape: Vec<usize> = o["shape"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect();
                    assert_eq!(a.shape, shape, "{path}");
                    let want = o["data"].as_array().unwrap();
                    match (&a.data, body.as_str().unwrap()) {
                        (ArrayData::Float(d), "float") => {
                            assert_eq!(d.len(), want.len(), "{path}");
                            for (x, y) in d.iter().zip(want) {
                                assert!(close(*x, y.as_f64().unwrap()), "{path}: {x} vs {y}");
                            }
                        }
                        (ArrayData::Int(d), "int") => {
                            let w: Vec<i64> = want.iter().map(|x| x.as_i64().unwrap()).collect();
                            assert_eq!(d, &w, "{path}");
                        }
                        (ArrayData::Bool(d), "bool") => {
                            let w: Vec<bool> = want.iter().map(|x| x.as_bool().unwrap()).collect();
                            assert_eq!(d, &w, "{path}");
                        }
                        (ArrayData::Str(d), "str") => {
                            let w: Vec<&str> = want.iter().map(|x| x.as_str().unwrap()).collect();
                            assert_eq!(d, &w, "{path}");
                        }
                        _ => fail(),
                    }
                }
                _ => fail(),
            }
        }
        _ => fail(),
    }
}

#[test]
fn every_protocol_and_numpy_spelling_decodes_to_the_same_values() {
    let expected: Json = serde_json::from_str(&std::fs::read_to_string(format!("{DATA}/expected.json")).unwrap()).unwrap();
    let files = expected["files"].as_array().unwrap();
    assert_eq!(files.len(), 6, "protocols 2, 3, 4 x numpy 1, 2");
    for f in files {
        let name = f.as_str().unwrap();
        let bytes = std::fs::read(format!("{DATA}/{name}")).unwrap();
        let v = pickle::from_slice(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        check(&v, &expected["value"], name);
        let labels = parse_label(&bytes).unwrap();
        assert_eq!(labels.len(), 3, "{name}");
        assert_eq!(labels[0].model, "mug_brown_starbucks_norm");
        assert!(!labels[0].handle_visible && labels[1].handle_visible);
        assert_eq!((labels[2].instance_id, labels[2].class_id), (7, 1));
    }
}

#[test]
fn label_with_an_unknown_global_names_it() {
    let bytes = std::fs::read(format!("{DATA}/label_unknown_global.pkl")).unwrap();
    let err = pickle::from_slice(&bytes).unwrap_err();
    assert!(
        matches!(&err, PickleError::UnsupportedGlobal { module, name, .. } if module == "datetime" && name == "date"),
        "{err}"
    );
    assert!(parse_label(&bytes).unwrap_err().to_string().contains("datetime.date"));
}

#[test]
fn protocol_5_and_truncated_files_are_clear_errors() {
    let bytes = std::fs::read(format!("{DATA}/label_p4_np2.pkl")).unwrap();
    for cut in [1, 10, bytes.len() / 2, bytes.len() - 1] {
        let err = pickle::from_slice(&bytes[..cut]).unwrap_err();
        assert!(!err.to_string().is_empty(), "cut at {cut}");
    }
    let mut p5 = bytes.clone();
    p5[1] = 5;
    assert!(pickle::from_slice(&p5).unwrap_err().to_string().contains("protocol 5"));
}

#[test]
fn fixture_labels_decode() {
    let bytes = std::fs::read(format!("{FIXTURE}/scene_1/0000_label.pkl")).unwrap();
    let labels = parse_label(&bytes).unwrap();
    let classes: Vec<i64> = labels.iter().map(|l| l.class_id).collect();
    assert_eq!(classes, vec![2, 1, 2, 5]);
    assert_eq!(labels[1].model, "bottle_shampoo_norm");
    for l in &labels {
        let r = l.rotation;
        assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-5);
        assert!((r.determinant() - 1.0).abs() < 1e-5);
    }
}
