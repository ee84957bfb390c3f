//! Probes a trained model's rotation heads: how large its rotation update is, how much
//! it changes when the observed cloud (or the estimate) is turned by 10°, and how the
//! heads weight the observed and prior point slots. A head that refines rotation must
//! react to the observed cloud; docs/training.md reports this probe for the shipped
//! model.
//!
//! ```sh
//! cargo run --release --example rotation_probe -- config/models/georef.safetensors
//! ```

use anyhow::Context;
use candle_core::{Device, Tensor};
use georef::geometry::PoseEstimate;
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::synth::{ModelLibrary, SceneConfig, Split};
use georef::train::batch::{make_batch, Sample};
use georef::train::data::held_out_objects;
use georef::train::noise::{Augment, InitNoise};
use georef::train::pose::{focalize, rot6d_to_matrix};
use nalgebra::{Matrix3, Point3, Rotation3, Unit, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

/// The angle between two rotations, degrees (clamped: rounding can push the cosine past 1).
fn angle_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let cos = (((a.transpose() * b).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    cos.acos().to_degrees()
}

fn main() -> anyhow::Result<()> {
    let weights = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "config/models/georef.safetensors".into()));
    let device = Device::Cpu;
    let cfg = Config::load(&Config::path_beside(&weights)).context("reading the model config beside the weights")?;
    let net = GeoRef::load(&cfg, &weights, &device)?;
    let library = ModelLibrary::load(&ModelLibrary::default_dir())?;
    let priors = Priors::load_dir(&Priors::shipped_dir())?;
    // The training runs' held-out set for seed 1: train instances, SPD-like initial poses.
    let scene = SceneConfig { split: Split::Train, seed: 1 ^ 0x4_e1d0, max_points: 1200, ..SceneConfig::default() };
    let objects = held_out_objects(&scene, &library, 4)?;
    let turn = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 0.3, 0.2)), 10f64.to_radians()).into_inner();

    // The update ΔR the network proposes for one object; the sampling seed is fixed so
    // that two calls differ only by what the caller changed.
    let delta = |s: &Sample, init: &PoseEstimate| -> anyhow::Result<Matrix3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let b = make_batch(
            std::slice::from_ref(s),
            Some(std::slice::from_ref(init)),
            &priors,
            cfg.num_points,
            &InitNoise::release(),
            &Augment::none(),
            &mut rng,
            &device,
        )?;
        let (obs, prior) = focalize(&b.initial, &b.observed, &b.prior_unit)?;
        let out = net.forward(&obs, &prior, &b.initial.size)?;
        let m = rot6d_to_matrix(&out.rot6d)?.flatten_all()?.to_vec1::<f32>()?;
        Ok(Matrix3::from_fn(|i, j| m[i * 3 + j] as f64))
    };

    println!("class     |ΔR|°  obs turned 10° → ΔR moves°  estimate turned 10° → ΔR moves°  needed°");
    let (mut sum_update, mut sum_obs, mut sum_est, mut count) = (0.0, 0.0, 0.0, 0.0);
    for (sample, init) in &objects {
        let d0 = delta(sample, init)?;
        // The object itself turned about the estimate's centre: the needed update turns with it.
        let c = init.translation;
        let mut turned = sample.clone();
        turned.points = sample
            .points
            .iter()
            .map(|p| {
                let w = turn * (Vector3::new(p.x as f64, p.y as f64, p.z as f64) - c) + c;
                Point3::new(w.x as f32, w.y as f32, w.z as f32)
            })
            .collect();
        let d_obs = delta(&turned, init)?;
        let d_est = delta(sample, &PoseEstimate { rotation: turn * init.rotation, ..*init })?;
        let update = angle_deg(&Matrix3::identity(), &d0);
        let (by_obs, by_est) = (angle_deg(&d0, &d_obs), angle_deg(&d0, &d_est));
        println!(
            "{:<8} {:>6.2} {:>28.2} {:>33.2} {:>8.1}",
            sample.category.name(),
            update,
            by_obs,
            by_est,
            angle_deg(&init.rotation, &sample.gt.rotation)
        );
        sum_update += update;
        sum_obs += by_obs;
        sum_est += by_est;
        count += 1.0;
    }
    println!(
        "mean     {:>6.2} {:>28.2} {:>33.2}   (a head that refines would move ΔR by ~10° when the object turns)",
        sum_update / count,
        sum_obs / count,
        sum_est / count
    );

    // Slot weights: the first num_points slots are the observed cloud, the rest the prior.
    let tensors = candle_core::safetensors::load(&weights, &device)?;
    let n = cfg.num_points;
    for head in ["rot_head.rot_head_x", "rot_head.rot_head_y", "ts_head.head_t", "ts_head.head_s"] {
        let get = |name: &str| -> anyhow::Result<Tensor> {
            tensors.get(&format!("{head}.{name}")).cloned().with_context(|| format!("{head}.{name} missing"))
        };
        let slots = get("conv_p.weight")?.flatten_all()?.to_vec1::<f32>()?;
        let rows: Vec<f32> = get("neck.0.weight")?.abs()?.flatten_from(1)?.mean(1)?.to_vec1()?;
        let bias = get("neck.0.bias")?.to_vec1::<f32>()?;
        println!(
            "{head:<20} slot weights: observed sum {:>6.3}, prior sum {:>6.3}; output rows mean |w| {:?}, bias {:?}",
            slots[..n].iter().sum::<f32>(),
            slots[n..].iter().sum::<f32>(),
            rows.iter().map(|v| (v * 1e4).round() / 1e4).collect::<Vec<_>>(),
            bias.iter().map(|v| (v * 1e3).round() / 1e3).collect::<Vec<_>>()
        );
    }
    Ok(())
}
