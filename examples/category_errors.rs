//! Per-category error medians after every refinement step: rotation (the y-axis angle
//! for symmetric objects and mugs with a hidden handle), the signed translation error in
//! the camera frame (x right, y down, z away from the camera) and the relative size error
//! per object axis. A metric says how often a category is right; this says in which
//! direction it is wrong (docs/training.md, "Session 6", uses it).
//!
//! ```sh
//! cargo run --release --example category_errors -- bags/bench.mcap [WEIGHTS] [ITERATIONS]
//! ```
//!
//! Detections and ground truth pair by stamp and id, as `georef synth` writes them.

use anyhow::Context;
use candle_core::Device;
use georef::calibrate::frames_with_truth;
use georef::frame::GroundTruthObject;
use georef::geometry::PoseEstimate;
use georef::priors::Priors;
use georef::refine::{load_network, GeoRefRefiner, PoseRefiner, RefineOptions};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// One error sample: rotation (degrees), translation (cm, camera frame), relative size.
type Errors = [f64; 7];

fn errors(est: &PoseEstimate, gt: &GroundTruthObject) -> Errors {
    let symmetric = matches!(gt.class.as_str(), "bottle" | "bowl" | "can") || (gt.class == "mug" && gt.handle_visible == Some(false));
    let r = &gt.estimate.rotation;
    let deg = if symmetric {
        est.rotation.column(1).dot(&r.column(1)).clamp(-1.0, 1.0).acos().to_degrees()
    } else {
        (((r.transpose() * est.rotation).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
    };
    let dt = (est.translation - gt.estimate.translation) * 100.0;
    let ds = (est.size - gt.estimate.size).component_div(&gt.estimate.size);
    [deg, dt.x, dt.y, dt.z, ds.x, ds.y, ds.z]
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let bag = PathBuf::from(args.next().context("usage: category_errors BAG [WEIGHTS] [ITERATIONS]")?);
    let weights = PathBuf::from(args.next().unwrap_or_else(|| "config/models/georef.safetensors".into()));
    let iterations: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(4);
    // The step gains beside the weights apply, as in `georef replay`.
    let (network, gains) = load_network(&weights, &Device::Cpu).map_err(anyhow::Error::msg)?;
    let refiner = GeoRefRefiner::new(network, Priors::load_dir(&Priors::shipped_dir())?, Device::Cpu).with_step_gains(gains);

    let (frames, _) = frames_with_truth(&bag)?;

    // class (mugs split by handle visibility) → step → samples
    let mut by_class: BTreeMap<String, Vec<Vec<Errors>>> = BTreeMap::new();
    let options = RefineOptions { iterations, seed: 0, first_step: 1 };
    for frame in &frames {
        let results = refiner.refine_batch(&frame.camera, &frame.detections, &options);
        for (r, gt) in results.into_iter().zip(&frame.truth) {
            let Ok(r) = r else { continue };
            let class = match (gt.class.as_str(), gt.handle_visible) {
                ("mug", Some(true)) => "mug (handle seen)".to_string(),
                ("mug", _) => "mug (handle hidden)".to_string(),
                (c, _) => c.to_string(),
            };
            let steps = by_class.entry(class).or_insert_with(|| vec![Vec::new(); iterations + 1]);
            for (k, pose) in r.trajectory.iter().enumerate() {
                steps[k].push(errors(pose, gt));
            }
        }
    }
    println!("medians; rotation °; translation cm (camera frame: x right, y down, z away); size error relative, object axes");
    println!("{:<20} {:>4} {:>5} {:>7} {:>6} {:>6} {:>6} {:>6} {:>7} {:>7} {:>7}", "class", "n", "step", "rot", "dx", "dy", "dz", "|dt|", "ds_x", "ds_y", "ds_z");
    for (class, steps) in &by_class {
        for (k, samples) in steps.iter().enumerate() {
            let col = |i: usize| median(samples.iter().map(|e| e[i]).collect());
            let norm = median(samples.iter().map(|e| (e[1] * e[1] + e[2] * e[2] + e[3] * e[3]).sqrt()).collect());
            println!(
                "{:<20} {:>4} {:>5} {:>7.2} {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>+7.3} {:>+7.3} {:>+7.3}",
                class,
                samples.len(),
                k,
                col(0),
                col(1),
                col(2),
                col(3),
                norm,
                col(4),
                col(5),
                col(6)
            );
        }
    }
    Ok(())
}
