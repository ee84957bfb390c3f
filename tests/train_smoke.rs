//! CI smoke tests of the training path: a few steps on a tiny batch reduce the loss,
//! a checkpoint round-trips (same outputs, and a resumed run continues identically),
//! and the initialisation is deterministic and starts as the identity update.

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use georef::geometry::{Camera, PoseEstimate};
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::synth::{observe, ModelLibrary, SensorNoise, Split};
use georef::train::batch::{make_batch, Batch, Sample};
use georef::train::checkpoint::{self, RunState};
use georef::train::data::is_symmetric;
use georef::train::init::{initialize, load_resized_point_slots};
use georef::train::loss::RotLoss;
use georef::train::noise::{Augment, InitNoise};
use georef::train::optim::{AdamW, AdamWConfig, Schedule};
use georef::train::trainer::{train_step, unroll, unroll_from, StepSampling, TrainConfig};
use nalgebra::{Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Smaller than `compact`, so a debug-build step takes well under a second.
fn tiny() -> Config {
    Config {
        num_points: 64,
        neighbors: 10,
        supports: 7,
        p_mat_conv1: 8,
        p_mat_conv2: 16,
        p_mat_conv3: 32,
        p_mat_fc1: 32,
        p_mat_fc2: 16,
        hs_conv_1: 8,
        f_mat_conv1: 8,
        f_mat_conv2: 16,
        f_mat_conv3: 32,
        f_mat_fc1: 32,
        f_mat_fc2: 16,
        hs_conv_2: 16,
        conv3: 16,
        conv4: 32,
        head_dim: 16,
        head_groups: 4,
        gn_eps: 1e-5,
    }
}

fn models_dir() -> std::path::PathBuf {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/nocs_models").into()
}

/// Rendered partial views of a few train instances (one per category).
fn samples() -> Vec<Sample> {
    let lib = ModelLibrary::load(&models_dir()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut out = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for (k, m) in lib.split(Split::Train).into_iter().enumerate() {
        if !seen.insert(m.category) {
            continue;
        }
        let rotation = Rotation3::from_euler_angles(-1.2 + 0.1 * k as f64, 0.3 * k as f64, 0.2).into_inner();
        let translation = Vector3::new(0.03 * (k as f64 - 3.0), 0.02, 0.7);
        let obs = observe(m, &rotation, &translation, &Camera::REAL275, &SensorNoise::default(), 800, &mut rng);
        assert!(obs.points.len() > 100, "{} rendered only {} points", m.name, obs.points.len());
        out.push(Sample {
            category: m.category,
            symmetric: is_symmetric(m.category, obs.handle_visible),
            points: obs.points,
            gt: PoseEstimate { rotation, translation, size: m.size },
        });
    }
    assert_eq!(out.len(), 6);
    out
}

fn batch(cfg: &Config, seed: u64) -> Batch {
    let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    make_batch(&samples(), None, &priors, cfg.num_points, &InitNoise::widened(), &Augment::default(), &mut rng, &Device::Cpu)
        .unwrap()
}

fn fresh(cfg: &Config, seed: u64) -> (VarMap, GeoRef, AdamW) {
    let vm = VarMap::new();
    let net = GeoRef::from_varmap(cfg, &vm, &Device::Cpu).unwrap();
    initialize(&vm, seed).unwrap();
    let opt = AdamW::new(vm.data().lock().unwrap().clone(), AdamWConfig::default()).unwrap();
    (vm, net, opt)
}

fn all_values(vm: &VarMap) -> Vec<(String, Vec<f32>)> {
    let data = vm.data().lock().unwrap();
    let mut v: Vec<(String, Vec<f32>)> = data
        .iter()
        .map(|(k, var)| (k.clone(), var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn a_few_steps_on_a_tiny_batch_reduce_the_loss() {
    let cfg = tiny();
    let (_vm, net, mut opt) = fresh(&cfg, 11);
    let b = batch(&cfg, 1);
    let (fx, fy) = (Camera::REAL275.fx, Camera::REAL275.fy);
    let (_, before, _) = unroll(&net, &b, 2, RotLoss::Angular, fx, fy).unwrap();
    for _ in 0..25 {
        let v = train_step(&net, &mut opt, &b, 2, 0, 5e-4, None, RotLoss::Angular, fx, fy).unwrap();
        assert!(v.iter().all(|l| l.total.is_finite()));
    }
    let (_, after, _) = unroll(&net, &b, 2, RotLoss::Angular, fx, fy).unwrap();
    let sum = |v: &[georef::train::loss::LossValues]| v.iter().map(|l| l.total).sum::<f64>();
    assert!(sum(&after) < 0.9 * sum(&before), "loss {:.4} -> {:.4}", sum(&before), sum(&after));
}

#[test]
fn tail_sampling_back_propagates_the_drawn_step_and_every_later_one() {
    let cfg = tiny();
    let (vm, net, _) = fresh(&cfg, 13);
    let b = batch(&cfg, 4);
    let (fx, fy) = (Camera::REAL275.fx, Camera::REAL275.fy);
    let (total, values, _) = unroll_from(&net, &b, 4, 2, RotLoss::Angular, fx, fy).unwrap();
    let tail: f64 = values[2..].iter().map(|l| l.total).sum();
    let got = total.to_scalar::<f32>().unwrap() as f64;
    assert!((got - tail).abs() < 1e-4 * tail.max(1.0), "graph loss {got} vs steps 3-4 {tail}");
    // The graph reaches the weights: a tail that dropped its steps would give no gradient.
    let grads = total.backward().unwrap();
    let data = vm.data().lock().unwrap();
    let w = data.get("rot_head.rot_head_x.neck.0.weight").expect("rotation head output conv");
    let g = grads.get(w.as_tensor()).expect("a gradient for the rotation head");
    assert!(g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0);
    // Runs saved before the rename spelled this mode `one`.
    let old: StepSampling = serde_json::from_str("\"one\"").unwrap();
    assert_eq!(old, StepSampling::Tail);
    assert_eq!(serde_json::to_string(&StepSampling::Tail).unwrap(), "\"tail\"");
}

#[test]
fn initialisation_is_seeded_and_starts_as_the_identity_update() {
    let cfg = tiny();
    let (a, net, _) = fresh(&cfg, 3);
    let (b, _, _) = fresh(&cfg, 3);
    let (c, _, _) = fresh(&cfg, 4);
    assert_eq!(all_values(&a), all_values(&b));
    assert_ne!(all_values(&a), all_values(&c));
    // A fresh network barely moves the estimate: no collapse to depth 0.
    let bt = batch(&cfg, 2);
    let (_, _, poses) = unroll(&net, &bt, 1, RotLoss::Angular, Camera::REAL275.fx, Camera::REAL275.fy).unwrap();
    let moved = (&poses[0].translation - &bt.initial.translation).unwrap().abs().unwrap().max_all().unwrap();
    assert!(moved.to_scalar::<f32>().unwrap() < 0.05);
}

#[test]
fn a_checkpoint_round_trips_and_a_resumed_run_continues_identically() {
    let cfg = tiny();
    let (fx, fy) = (Camera::REAL275.fx, Camera::REAL275.fy);
    let (vm, net, mut opt) = fresh(&cfg, 21);
    let b = batch(&cfg, 3);
    for _ in 0..3 {
        train_step(&net, &mut opt, &b, 2, 0, 1e-3, Some(1.0), RotLoss::Columns, fx, fy).unwrap();
    }
    let train = TrainConfig {
        seed: 21,
        batch: 6,
        iterations: 10,
        steps: 2,
        step_warmup: 0,
        step_sampling: georef::train::trainer::StepSampling::All,
        schedule: Schedule { base: 1e-3, warmup: 1, total: 10, anneal_start: 0.72, final_factor: 0.01 },
        noise: InitNoise::widened(),
        augment: Augment::default(),
        fx,
        fy,
        clip_grad: Some(1.0),
        output_gains: georef::train::trainer::OutputGains { xy: 50.0, z: 0.2, size: 0.2, rot: 3.0 },
        rot_loss: RotLoss::Columns,
        trans_loss_weight: 1.0,
    };
    // Every head's output conv takes its factor (an unknown name would be an error).
    georef::train::trainer::apply_lr_gains(&mut opt, &train).unwrap();
    let state = RunState {
        iteration: 3,
        train,
        best_score: 1.0,
        best_iteration: 3,
        last_eval: None,
        wall_s: 1.0,
    };
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("last");
    checkpoint::save(&ck, &vm, &cfg, Some(&opt), &state).unwrap();
    assert_eq!(Config::load(&ck.join(checkpoint::MODEL_CONFIG)).unwrap(), cfg);

    // Weights differ before loading, match after; the outputs are the same.
    let (mut vm2, net2, mut opt2) = fresh(&cfg, 99);
    let loaded = checkpoint::load(&ck, &mut vm2, Some(&mut opt2)).unwrap();
    assert_eq!(loaded, state);
    // The factors are run settings: a resume applies them again, as `georef train` does.
    georef::train::trainer::apply_lr_gains(&mut opt2, &loaded.train).unwrap();
    assert_eq!(opt2.step_count(), 3);
    assert_eq!(all_values(&vm), all_values(&vm2));
    let out = |n: &GeoRef| {
        let (obs, prior) = georef::train::pose::focalize(&b.initial, &b.observed, &b.prior_unit).unwrap();
        let o = n.forward_train(&obs, &prior, &b.initial.size).unwrap();
        Tensor::cat(&[o.rot6d, o.dt, o.ds], 1).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    assert_eq!(out(&net), out(&net2));
    // The shipped-weights path loads the same file.
    let shipped = GeoRef::load(&cfg, &ck.join(checkpoint::WEIGHTS), &Device::Cpu).unwrap();
    let fast = {
        let (obs, prior) = georef::train::pose::focalize(&b.initial, &b.observed, &b.prior_unit).unwrap();
        let o = shipped.forward(&obs, &prior, &b.initial.size).unwrap();
        Tensor::cat(&[o.rot6d, o.dt, o.ds], 1).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    for (x, y) in fast.iter().zip(out(&net)) {
        assert!((x - y).abs() <= 1e-3 * (1.0 + y.abs()), "{x} vs {y}");
    }

    // One more step from either copy (same optimiser moments) gives the same weights.
    train_step(&net, &mut opt, &b, 2, 0, 1e-3, Some(1.0), RotLoss::Columns, fx, fy).unwrap();
    train_step(&net2, &mut opt2, &b, 2, 0, 1e-3, Some(1.0), RotLoss::Columns, fx, fy).unwrap();
    assert_eq!(all_values(&vm), all_values(&vm2));

    // A checkpoint of another model is refused with a reason.
    let mut other = cfg.clone();
    other.head_dim = 32;
    let (mut vm3, _, mut opt3) = fresh(&other, 1);
    let err = checkpoint::load(&ck, &mut vm3, Some(&mut opt3)).unwrap_err().to_string();
    assert!(err.contains("model.safetensors"), "{err}");
}

#[test]
fn weights_move_to_another_point_count_with_their_slot_weights_resampled() {
    let small = tiny();
    let (vm, _, _) = fresh(&small, 5);
    // Distinct slot weights, so a wrong mapping shows.
    for (name, var) in vm.data().lock().unwrap().iter() {
        if name.ends_with("conv_p.weight") {
            let n = var.as_tensor().elem_count();
            let w: Vec<f32> = (0..n).map(|i| 1.0 + i as f32).collect();
            var.set(&Tensor::from_vec(w, var.as_tensor().shape(), &Device::Cpu).unwrap()).unwrap();
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("small.safetensors");
    vm.save(&file).unwrap();

    let large = Config { num_points: 2 * small.num_points, ..small.clone() };
    let (big, _, _) = fresh(&large, 6);
    let resized = load_resized_point_slots(&big, &file, small.num_points, large.num_points).unwrap();
    assert_eq!(resized.len(), 4, "{resized:?}");
    let (old, new) = (all_values(&vm), all_values(&big));
    let n = small.num_points;
    for ((name, a), (name_b, b)) in old.iter().zip(&new) {
        assert_eq!(name, name_b);
        if !name.ends_with("conv_p.weight") {
            assert_eq!(a, b, "{name} changed");
            continue;
        }
        assert_eq!(b.len(), 4 * n);
        for j in 0..2 * n {
            assert_eq!(b[j], a[j % n] * 0.5, "{name}: observed slot {j}");
        }
        for i in 0..2 * n {
            let want = if i < n { a[n + i] } else { 0.0 };
            assert_eq!(b[2 * n + i], want, "{name}: prior slot {i}");
        }
    }
    // The sum over observed slots is kept: the same mean feature gives the same output.
    let sum = |w: &[f32], k: usize| w[..k].iter().sum::<f32>();
    let (a, b) = (&old.iter().find(|(k, _)| k.ends_with("conv_p.weight")).unwrap().1, &new.iter().find(|(k, _)| k.ends_with("conv_p.weight")).unwrap().1);
    assert!((sum(a, n) - sum(b, 2 * n)).abs() < 1e-3);

    // A file whose slots fit neither count is refused with the variable's name.
    let err = load_resized_point_slots(&big, &file, small.num_points + 1, large.num_points).unwrap_err();
    assert!(err.to_string().contains("conv_p.weight"), "{err}");
}
