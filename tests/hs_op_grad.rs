//! The fused HS aggregation op against the same formula written with candle tensor ops
//! (gather, ReLU, max, mean): equal outputs, and equal gradients from candle's autograd.

use candle_core::{Device, Tensor, Var, D};
use georef::model::hs_op::HsGraph;
use georef::model::knn;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

const CLOUDS: usize = 3;
const N: usize = 40;
const K: usize = 6;
const S: usize = 3;
const C: usize = 5;

struct Case {
    v: Vec<f32>,
    local: Vec<u32>,
    global: Vec<u32>,
}

fn case(seed: u64) -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let v: Vec<f32> = (0..CLOUDS * N * 3).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let mut local = vec![0u32; CLOUDS * N * K];
    knn::knn_points(georef::model::CpuMode::default(), &v, CLOUDS, N, K, &mut local);
    let global = local.iter().enumerate().map(|(e, &j)| j + ((e / (N * K)) * N) as u32).collect();
    Case { v, local, global }
}

fn random(rng: &mut ChaCha8Rng, shape: (usize, usize)) -> Tensor {
    let data: Vec<f32> = (0..shape.0 * shape.1).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    Tensor::from_vec(data, shape, &Device::Cpu).unwrap()
}

/// `mean_s max_j relu(d_ij · dirs) · sup_j` with tensor ops; `sup` None is the surface form.
fn reference(c: &Case, dirs: &Tensor, sup: Option<&Tensor>) -> Tensor {
    let dev = Device::Cpu;
    let rows = CLOUDS * N;
    let v = Tensor::from_vec(c.v.clone(), (rows, 3), &dev).unwrap();
    let idx = Tensor::from_vec(c.global.clone(), rows * K, &dev).unwrap();
    let d = v.index_select(&idx, 0).unwrap().reshape((rows, K, 3)).unwrap().broadcast_sub(&v.unsqueeze(1).unwrap()).unwrap();
    let len = d.sqr().unwrap().sum_keepdim(D::Minus1).unwrap().sqrt().unwrap().maximum(1e-12).unwrap();
    let d = d.broadcast_div(&len).unwrap();
    let th = d.reshape((rows * K, 3)).unwrap().matmul(dirs).unwrap().relu().unwrap().reshape((rows, K, S * C)).unwrap();
    let act = match sup {
        Some(sup) => (th * sup.index_select(&idx, 0).unwrap().reshape((rows, K, S * C)).unwrap()).unwrap(),
        None => th,
    };
    act.reshape((rows, K, S, C)).unwrap().max(1).unwrap().mean(1).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

fn graph(c: &Case) -> HsGraph {
    HsGraph::new(Arc::new(c.v.clone()), Arc::new(c.local.clone()), N, K).unwrap()
}

#[test]
fn hs_layer_aggregation_matches_tensor_ops_with_gradients() {
    for seed in [1u64, 2, 3] {
        let c = case(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
        let rows = CLOUDS * N;
        let y = Var::from_tensor(&random(&mut rng, (rows, (S + 1) * C))).unwrap();
        let dirs = Var::from_tensor(&random(&mut rng, (3, S * C))).unwrap();
        let w = random(&mut rng, (rows, C));

        let fused = graph(&c).aggregate(y.as_tensor(), dirs.as_tensor(), C, S).unwrap();
        let centre = y.as_tensor().narrow(1, 0, C).unwrap();
        let support = y.as_tensor().narrow(1, C, S * C).unwrap().contiguous().unwrap();
        let tensor_ops = (centre + reference(&c, dirs.as_tensor(), Some(&support))).unwrap();
        assert!(max_abs_diff(&fused, &tensor_ops) < 1e-5, "forward differs");

        let g_fused = (fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g_ref = (tensor_ops * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in [("features", &y), ("directions", &dirs)] {
            let a = g_fused.get(var.as_tensor()).unwrap();
            let b = g_ref.get(var.as_tensor()).unwrap();
            let scale = b.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
            assert!(scale > 0.0, "{name}: the reference gradient is zero");
            let diff = max_abs_diff(a, b);
            assert!(diff < 1e-5 * scale.max(1.0), "{name} gradient differs by {diff} (scale {scale}), seed {seed}");
        }
    }
}

#[test]
fn surface_aggregation_matches_tensor_ops_with_gradients() {
    let c = case(7);
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let dirs = Var::from_tensor(&random(&mut rng, (3, S * C))).unwrap();
    let w = random(&mut rng, (CLOUDS * N, C));
    let fused = graph(&c).surface(dirs.as_tensor(), C, S).unwrap();
    let tensor_ops = reference(&c, dirs.as_tensor(), None);
    assert!(max_abs_diff(&fused, &tensor_ops) < 1e-5);
    let a = (fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
    let b = (tensor_ops * &w).unwrap().sum_all().unwrap().backward().unwrap();
    let (a, b) = (a.get(dirs.as_tensor()).unwrap(), b.get(dirs.as_tensor()).unwrap());
    assert!(max_abs_diff(a, b) < 1e-4, "directions gradient differs by {}", max_abs_diff(a, b));
}

#[test]
fn a_graph_that_does_not_fit_is_an_error() {
    let c = case(1);
    // A neighbour index outside its cloud.
    let mut bad = c.local.clone();
    bad[0] = N as u32;
    assert!(HsGraph::new(Arc::new(c.v.clone()), Arc::new(bad), N, K).is_err());
    // Features of the wrong width.
    let g = graph(&c);
    let y = Tensor::zeros((CLOUDS * N, S * C), candle_core::DType::F32, &Device::Cpu).unwrap();
    let dirs = Tensor::zeros((3, S * C), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(g.aggregate(&y, &dirs, C, S).is_err());
}
