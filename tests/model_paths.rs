//! The fast inference path and the differentiable candle path compute the same outputs;
//! the candle path carries gradients; batching does not mix detections.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use georef::model::{Config, GeoRef, HeadOutputs};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/georef_parity")).join(name)
}

fn vals(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

/// max |a − b| / max |b| per head output.
fn rel_dev(a: &HeadOutputs, b: &HeadOutputs) -> [f32; 3] {
    let d = |x: &Tensor, y: &Tensor| {
        let (x, y) = (vals(x), vals(y));
        let scale = y.iter().fold(0f32, |m, v| m.max(v.abs()));
        x.iter().zip(&y).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max) / scale
    };
    [d(&a.rot6d, &b.rot6d), d(&a.dt, &b.dt), d(&a.ds, &b.ds)]
}

/// Random weights at a scale where every layer matters (the release's head init would
/// make the heads' outputs tiny).
fn randomize(varmap: &VarMap, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let fan_in: usize = if dims.len() >= 2 { dims[1..].iter().product() } else { 1 };
        let scale = if name.ends_with(".weights") { 1.0 / (dims[0] as f32).sqrt() } else { 1.0 / (fan_in as f32).sqrt() };
        let is_gn_gain = dims.len() == 1 && name.contains(".layers.") && name.ends_with(".weight");
        let v: Vec<f32> = (0..var.elem_count())
            .map(|_| {
                let u: f32 = rng.random_range(-1.0..1.0);
                if is_gn_gain { 1.0 + 0.2 * u } else { scale * u * 1.7 }
            })
            .collect();
        var.set(&Tensor::from_vec(v, dims, &Device::Cpu).unwrap()).unwrap();
    }
}

/// Random focalized inputs: an observed blob and a posed, scaled unit-box prior.
fn random_inputs(batch: usize, n: usize, seed: u64) -> (Tensor, Tensor, Tensor) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut obs = Vec::new();
    let mut prior = Vec::new();
    let mut size = Vec::new();
    for _ in 0..batch {
        let s: [f32; 3] = [rng.random_range(0.05..0.3), rng.random_range(0.05..0.3), rng.random_range(0.05..0.3)];
        for _ in 0..n {
            for &si in &s {
                obs.push(rng.random_range(-0.6..0.6) * si);
                prior.push(rng.random_range(-0.5..0.5) * si);
            }
        }
        size.extend(s);
    }
    (
        Tensor::from_vec(obs, (batch, n, 3), &Device::Cpu).unwrap(),
        Tensor::from_vec(prior, (batch, n, 3), &Device::Cpu).unwrap(),
        Tensor::from_vec(size, (batch, 3), &Device::Cpu).unwrap(),
    )
}

fn fixture_inputs() -> (Tensor, Tensor, Tensor) {
    let t = candle_core::safetensors::load(fixture("cases.safetensors"), &Device::Cpu).unwrap();
    let (o, p) = (&t["input.observed"], &t["input.prior"]);
    let (r, tr, s) = (&t["input.rotation"], &t["input.translation"], &t["input.size"]);
    let obs = o.broadcast_sub(&tr.unsqueeze(1).unwrap()).unwrap();
    let prior = p.broadcast_mul(&s.unsqueeze(1).unwrap()).unwrap().matmul(&r.transpose(1, 2).unwrap()).unwrap();
    (obs, prior, s.clone())
}

#[test]
fn paths_agree_on_the_fixture() {
    let net = GeoRef::load(&Config::paper(), &fixture("weights.safetensors"), &Device::Cpu).unwrap();
    let (obs, prior, size) = fixture_inputs();
    let dev = rel_dev(&net.forward(&obs, &prior, &size).unwrap(), &net.forward_train(&obs, &prior, &size).unwrap());
    println!("paper, fixture: relative deviation rot6d {:.1e}, dt {:.1e}, ds {:.1e}", dev[0], dev[1], dev[2]);
    assert!(dev.iter().all(|&d| d <= 1e-4), "{dev:?}");
}

#[test]
fn paths_agree_on_random_compact_weights() {
    let cfg = Config::compact();
    let varmap = VarMap::new();
    let mut net = GeoRef::from_varmap(&cfg, &varmap, &Device::Cpu).unwrap();
    randomize(&varmap, 7);
    net.sync_fast().unwrap();
    for seed in 0..3 {
        let (obs, prior, size) = random_inputs(3, cfg.num_points(), seed);
        let fast = net.forward(&obs, &prior, &size).unwrap();
        let train = net.forward_train(&obs, &prior, &size).unwrap();
        let dev = rel_dev(&fast, &train);
        println!("compact, random inputs {seed}: relative deviation rot6d {:.1e}, dt {:.1e}, ds {:.1e}", dev[0], dev[1], dev[2]);
        assert!(dev.iter().all(|&d| d <= 1e-4), "{dev:?}");
        let scale = vals(&train.rot6d).iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 1e-2, "random weights should give non-trivial outputs");
    }
}

#[test]
fn batching_does_not_mix_detections() {
    let cfg = Config::compact();
    let varmap = VarMap::new();
    let mut net = GeoRef::from_varmap(&cfg, &varmap, &Device::Cpu).unwrap();
    randomize(&varmap, 3);
    net.sync_fast().unwrap();
    let (obs, prior, size) = random_inputs(3, cfg.num_points(), 11);
    let all = net.forward(&obs, &prior, &size).unwrap();
    for bi in 0..3 {
        let one = |t: &Tensor| t.narrow(0, bi, 1).unwrap();
        let single = net.forward(&one(&obs), &one(&prior), &one(&size)).unwrap();
        let part = HeadOutputs { rot6d: one(&all.rot6d), dt: one(&all.dt), ds: one(&all.ds) };
        let dev = rel_dev(&part, &single);
        assert!(dev.iter().all(|&d| d <= 1e-5), "detection {bi}: {dev:?}");
    }
}

#[test]
fn candle_path_carries_gradients_to_every_parameter() {
    let cfg = Config::compact();
    let varmap = VarMap::new();
    let net = GeoRef::from_varmap(&cfg, &varmap, &Device::Cpu).unwrap();
    randomize(&varmap, 5);
    let (obs, prior, size) = random_inputs(2, cfg.num_points(), 1);
    let out = net.forward_train(&obs, &prior, &size).unwrap();
    let loss = (out.rot6d.sqr().unwrap().sum_all().unwrap() + out.dt.abs().unwrap().sum_all().unwrap() + out.ds.sum_all().unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    let vars = varmap.all_vars();
    assert_eq!(vars.len(), cfg.parameter_shapes().len());
    for var in &vars {
        let g = grads.get(var.as_tensor()).expect("every parameter gets a gradient");
        let g = vals(g);
        assert!(g.iter().all(|x| x.is_finite()), "non-finite gradient");
        assert!(g.iter().any(|&x| x != 0.0), "a parameter with an all-zero gradient (shape {:?})", var.dims());
    }
}

#[test]
fn wrong_input_shapes_are_errors() {
    let cfg = Config::compact();
    let net = GeoRef::from_varmap(&cfg, &VarMap::new(), &Device::Cpu).unwrap();
    let n = cfg.num_points();
    let z = |d: &[usize]| Tensor::zeros(d, DType::F32, &Device::Cpu).unwrap();
    assert!(net.forward(&z(&[1, n - 1, 3]), &z(&[1, n - 1, 3]), &z(&[1, 3])).is_err());
    assert!(net.forward(&z(&[2, n, 3]), &z(&[1, n, 3]), &z(&[2, 3])).is_err());
    assert!(net.forward_train(&z(&[0, n, 3]), &z(&[0, n, 3]), &z(&[0, 3])).is_err());
}
