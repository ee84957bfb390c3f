//! Checkpoint loading: both fixture formats, and clear errors for bad checkpoints.

use candle_core::{DType, Device, Tensor};
use georef::model::{load_checkpoint, Config, GeoRef, WeightsError};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/georef_parity")).join(name)
}

fn fixture_tensors() -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixture("weights.safetensors"), &Device::Cpu).unwrap()
}

fn write(dir: &Path, name: &str, tensors: &HashMap<String, Tensor>) -> PathBuf {
    let path = dir.join(name);
    candle_core::safetensors::save(tensors, &path).unwrap();
    path
}

#[test]
fn safetensors_and_pth_hold_the_same_tensors() {
    let cfg = Config::paper();
    let st = load_checkpoint(&cfg, &fixture("weights.safetensors"), &Device::Cpu).unwrap();
    let pth = load_checkpoint(&cfg, &fixture("weights.pth"), &Device::Cpu).unwrap();
    assert_eq!(st.len(), cfg.parameter_shapes().len(), "the unused norms are dropped");
    assert_eq!(st.len(), pth.len());
    for (name, t) in &st {
        let diff = (t - &pth[name]).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap();
        assert_eq!(diff.to_scalar::<f32>().unwrap(), 0.0, "{name} differs between the files");
    }
}

#[test]
fn pth_with_the_wrong_preset_names_the_first_bad_shape() {
    let err = load_checkpoint(&Config::compact(), &fixture("weights.pth"), &Device::Cpu).unwrap_err();
    match &err {
        WeightsError::Shape { name, expected, found, .. } => {
            assert_eq!(name, "feat_net.p_mat.conv1.weight");
            assert_eq!(expected, &vec![32, 3, 1]);
            assert_eq!(found, &vec![64, 3, 1]);
        }
        other => panic!("expected a shape error, got {other}"),
    }
    let msg = GeoRef::load(&Config::compact(), &fixture("weights.pth"), &Device::Cpu).err().unwrap().to_string();
    assert!(msg.contains("feat_net.p_mat.conv1.weight"), "{msg}");
}

#[test]
fn missing_unexpected_and_misshapen_tensors_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Config::paper();

    let mut missing = fixture_tensors();
    missing.remove("ts_head.head_s.conv_p.bias");
    missing.remove("feat_net.conv4.weight");
    let err = load_checkpoint(&cfg, &write(dir.path(), "missing.safetensors", &missing), &Device::Cpu).unwrap_err();
    match &err {
        WeightsError::Missing { count, first, .. } => {
            assert_eq!(*count, 2);
            assert_eq!(first, &vec!["feat_net.conv4.weight".to_string(), "ts_head.head_s.conv_p.bias".to_string()]);
        }
        other => panic!("expected missing tensors, got {other}"),
    }

    let mut extra = fixture_tensors();
    extra.insert("feat_net.conv5.weight".into(), Tensor::zeros((2, 2), DType::F32, &Device::Cpu).unwrap());
    let err = load_checkpoint(&cfg, &write(dir.path(), "extra.safetensors", &extra), &Device::Cpu).unwrap_err();
    assert!(matches!(&err, WeightsError::Unexpected { count: 1, first, .. } if first[0] == "feat_net.conv5.weight"), "{err}");

    let mut bad_shape = fixture_tensors();
    bad_shape.insert("rot_head.rot_head_y.layers.3.weight".into(), Tensor::zeros((256, 256), DType::F32, &Device::Cpu).unwrap());
    let err = load_checkpoint(&cfg, &write(dir.path(), "shape.safetensors", &bad_shape), &Device::Cpu).unwrap_err();
    assert!(err.to_string().contains("rot_head.rot_head_y.layers.3.weight"), "{err}");
    assert!(matches!(err, WeightsError::Shape { count: 1, .. }));

    let mut ints = fixture_tensors();
    ints.insert("feat_net.conv4.bias".into(), Tensor::zeros(1024, DType::U32, &Device::Cpu).unwrap());
    let err = load_checkpoint(&cfg, &write(dir.path(), "ints.safetensors", &ints), &Device::Cpu).unwrap_err();
    assert!(matches!(&err, WeightsError::DType { name, .. } if name == "feat_net.conv4.bias"), "{err}");
}

#[test]
fn unused_norms_are_tolerated_and_f64_is_converted() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = fixture_tensors();
    assert!(t.contains_key("rot_head.rot_head_x.norm.weight"), "the fixture carries the unused norms");
    t.remove("rot_head.rot_head_x.norm.weight");
    let b = t["feat_net.conv4.bias"].to_dtype(DType::F64).unwrap();
    t.insert("feat_net.conv4.bias".into(), b);
    let loaded = load_checkpoint(&Config::paper(), &write(dir.path(), "ok.safetensors", &t), &Device::Cpu).unwrap();
    assert_eq!(loaded["feat_net.conv4.bias"].dtype(), DType::F32);
}

#[test]
fn unreadable_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Config::paper();
    let err = load_checkpoint(&cfg, &dir.path().join("absent.safetensors"), &Device::Cpu).unwrap_err();
    assert!(matches!(err, WeightsError::Io { .. }), "{err}");
    for (name, bytes) in [("garbage.safetensors", &b"\xff\xff\xff\xff\xff\xff\xff\x7fnot a header"[..]), ("empty.pth", &b""[..]), ("zip.pth", &b"PK\x03\x04broken zip"[..])] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let err = load_checkpoint(&cfg, &path, &Device::Cpu).unwrap_err();
        assert!(matches!(err, WeightsError::Format { .. }), "{name}: {err}");
    }
}

#[test]
fn config_beside_weights_selects_the_preset() {
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("net.pth");
    std::fs::copy(fixture("weights.pth"), &weights).unwrap();
    assert_eq!(Config::load_beside(&weights).unwrap(), Config::paper());
    Config::compact().save(&Config::path_beside(&weights)).unwrap();
    let cfg = Config::load_beside(&weights).unwrap();
    assert!(GeoRef::load(&cfg, &weights, &Device::Cpu).is_err(), "a compact config does not fit paper weights");
}
