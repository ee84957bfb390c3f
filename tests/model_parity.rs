//! Parity with the authors' release, recorded in `shared/fixtures/georef_parity`: both
//! weight files, both forward paths, iteration-1 features and head outputs, and the poses
//! of four refinement steps (with a pose update local to this test).

use candle_core::{Device, Tensor};
use georef::model::{Config, CpuMode, GeoRef, HeadOutputs};
use nalgebra::{Matrix3, Vector3};
use std::collections::HashMap;
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/georef_parity")).join(name)
}

struct Cases {
    t: HashMap<String, Tensor>,
    b: usize,
}

impl Cases {
    fn load() -> Cases {
        let t = candle_core::safetensors::load(fixture("cases.safetensors"), &Device::Cpu).unwrap();
        let b = t["input.observed"].dim(0).unwrap();
        Cases { t, b }
    }
    fn f64s(&self, key: &str) -> Vec<f64> {
        self.t[key].flatten_all().unwrap().to_dtype(candle_core::DType::F64).unwrap().to_vec1().unwrap()
    }
}

#[derive(Clone)]
struct Pose {
    r: Matrix3<f64>,
    t: Vector3<f64>,
    s: Vector3<f64>,
}

/// Step 1 of the architecture doc: obs = O − t0, prior = R0 (s0 ⊙ p), as f32 tensors.
fn focalize(cases: &Cases, poses: &[Pose]) -> (Tensor, Tensor, Tensor) {
    let n = cases.t["input.observed"].dim(1).unwrap();
    let o = cases.f64s("input.observed");
    let p = cases.f64s("input.prior");
    let (mut obs, mut prior, mut size) = (Vec::new(), Vec::new(), Vec::new());
    for (bi, pose) in poses.iter().enumerate() {
        for i in 0..n {
            let at = (bi * n + i) * 3;
            let oi = Vector3::new(o[at], o[at + 1], o[at + 2]) - pose.t;
            let ki = pose.r * Vector3::new(p[at], p[at + 1], p[at + 2]).component_mul(&pose.s);
            obs.extend(oi.iter().map(|&x| x as f32));
            prior.extend(ki.iter().map(|&x| x as f32));
        }
        size.extend(pose.s.iter().map(|&x| x as f32));
    }
    let b = poses.len();
    (
        Tensor::from_vec(obs, (b, n, 3), &Device::Cpu).unwrap(),
        Tensor::from_vec(prior, (b, n, 3), &Device::Cpu).unwrap(),
        Tensor::from_vec(size, (b, 3), &Device::Cpu).unwrap(),
    )
}

fn initial_poses(cases: &Cases) -> Vec<Pose> {
    let (r, t, s) = (cases.f64s("input.rotation"), cases.f64s("input.translation"), cases.f64s("input.size"));
    (0..cases.b)
        .map(|bi| Pose {
            r: Matrix3::from_row_slice(&r[bi * 9..bi * 9 + 9]),
            t: Vector3::from_row_slice(&t[bi * 3..bi * 3 + 3]),
            s: Vector3::from_row_slice(&s[bi * 3..bi * 3 + 3]),
        })
        .collect()
}

/// The release's update: rot6d → ΔR (Gram–Schmidt on a, b), image-space translation, Δs.
fn update(pose: &Pose, rot6d: &[f64], dt: &[f64], ds: &[f64], fx: f64, fy: f64) -> Pose {
    let a = Vector3::new(rot6d[0], rot6d[1], rot6d[2]);
    let b = Vector3::new(rot6d[3], rot6d[4], rot6d[5]);
    let x = a.normalize();
    let z = x.cross(&b).normalize();
    let y = z.cross(&x);
    let dr = Matrix3::from_columns(&[x, y, z]);
    let z1 = dt[2] * pose.t.z;
    let t = Vector3::new(z1 * (dt[0] / fx + pose.t.x / pose.t.z), z1 * (dt[1] / fy + pose.t.y / pose.t.z), z1);
    Pose { r: dr * pose.r, t, s: pose.s + Vector3::new(ds[0], ds[1], ds[2]) }
}

fn vals(t: &Tensor) -> Vec<f64> {
    t.flatten_all().unwrap().to_dtype(candle_core::DType::F64).unwrap().to_vec1().unwrap()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// Runs the 4 steps with one forward path, checking everything against the fixture; the
/// fast path in every instruction set this CPU has (`GEOREF_CPU`'s modes).
fn check(weights: &str, train_path: bool) {
    let mut net = GeoRef::load(&Config::paper(), &fixture(weights), &Device::Cpu).unwrap();
    if train_path {
        check_net(&net, &format!("{weights} candle"), true);
        return;
    }
    let modes = CpuMode::supported();
    assert!(modes.contains(&CpuMode::Portable));
    for mode in modes {
        net.set_cpu_mode(mode).unwrap();
        assert_eq!(net.cpu_mode(), mode);
        check_net(&net, &format!("{weights} fast {mode}"), false);
    }
}

fn check_net(net: &GeoRef, label: &str, train_path: bool) {
    let cases = Cases::load();
    let k = cases.f64s("input.camera_k");
    let mut poses = initial_poses(&cases);
    for step in 1..=4 {
        let (obs, prior, size) = focalize(&cases, &poses);
        let (out, feats): (HeadOutputs, _) = if train_path {
            net.forward_train_with_features(&obs, &prior, &size).unwrap()
        } else {
            net.forward_with_features(&obs, &prior, &size).unwrap()
        };
        let (rot6d, dt, ds) = (vals(&out.rot6d), vals(&out.dt), vals(&out.ds));
        if step == 1 {
            for (name, got) in [
                ("feat_r", &feats.feat_r),
                ("feat_ts", &feats.feat_ts),
                ("kps_feat_r", &feats.kps_feat_r),
                ("kps_feat_ts", &feats.kps_feat_ts),
            ] {
                let want = &cases.t[&format!("iter1.{name}")]; // (B, C, 64)
                let cols = want.dim(2).unwrap();
                let got = got.narrow(2, 0, cols).unwrap();
                for bi in 0..cases.b {
                    let w = vals(&want.get(bi).unwrap());
                    let g = vals(&got.get(bi).unwrap());
                    let scale = w.iter().fold(0f64, |m, x| m.max(x.abs()));
                    let dev = max_abs_diff(&g, &w) / scale;
                    println!("{label}: iter1.{name}[{bi}] max |Δ| / max |f| = {dev:.2e}");
                    assert!(dev <= 2e-2, "{label}: iter1.{name} sample {bi} deviates by {dev} of its scale");
                }
            }
            for (name, got) in [("rot6d", &rot6d), ("dt", &dt), ("ds", &ds)] {
                let dev = max_abs_diff(got, &cases.f64s(&format!("iter1.{name}")));
                println!("{label}: iter1.{name} max |Δ| = {dev:.2e}");
                assert!(dev <= 1e-4, "{label}: iter1.{name} deviates by {dev}");
            }
        }
        poses = (0..cases.b)
            .map(|bi| {
                update(&poses[bi], &rot6d[bi * 6..bi * 6 + 6], &dt[bi * 3..bi * 3 + 3], &ds[bi * 3..bi * 3 + 3], k[bi * 9], k[bi * 9 + 4])
            })
            .collect();
        let (r, t, s) = (
            cases.f64s(&format!("iter{step}.rotation")),
            cases.f64s(&format!("iter{step}.translation")),
            cases.f64s(&format!("iter{step}.size")),
        );
        let got_r: Vec<f64> = poses.iter().flat_map(|p| p.r.transpose().iter().copied().collect::<Vec<_>>()).collect();
        let got_t: Vec<f64> = poses.iter().flat_map(|p| p.t.iter().copied().collect::<Vec<_>>()).collect();
        let got_s: Vec<f64> = poses.iter().flat_map(|p| p.s.iter().copied().collect::<Vec<_>>()).collect();
        let (dr, dt_, ds_) = (max_abs_diff(&got_r, &r), max_abs_diff(&got_t, &t), max_abs_diff(&got_s, &s));
        println!("{label}: iter{step} rotation {dr:.2e}, translation {dt_:.2e} m, size {ds_:.2e} m");
        assert!(dr <= 1e-4 && dt_ <= 1e-5 && ds_ <= 1e-5, "{label}: iter{step} pose deviates: R {dr}, t {dt_}, s {ds_}");
    }
}

#[test]
fn fast_path_safetensors() {
    check("weights.safetensors", false);
}

#[test]
fn fast_path_pth() {
    check("weights.pth", false);
}

/// The candle path on one file suffices: the files hold identical tensors
/// (`model_weights`), and the paths agree with each other (`model_paths`).
#[test]
fn candle_path_safetensors() {
    check("weights.safetensors", true);
}
