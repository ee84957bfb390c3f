//! The translation of each category on a bag with ground truth: the share of detections
//! within 2 cm and the median error (cm) of the initial estimate, of the network after each
//! step (step gains, no final alignment), of the final alignment's fitted centre (the fit
//! the shipped gains choose; a detection's own instance is left out of the shapes, as
//! `georef calibrate` does) and of the network moved by the shipped share of the fitted
//! centre's shift; then the median signed error of the network's last step, in the
//! camera's axes and in the object's. For the analysis in docs/training.md, "Session 23".
//!
//! ```sh
//! cargo run --release --example centre_probe -- runs/val-test-s16.mcap
//! ```
use anyhow::Context;
use georef::calibrate::{frames_with_truth, own_shape};
use georef::geometry::Category;
use georef::priors::Priors;
use georef::refine::align::{aligned_rotation_among, AlignConfig, AlignPrior};
use georef::refine::{load_network, PoseRefiner, RefineOptions};
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::path::Path;

mod probe;

use probe::median;

/// Per detection: the errors (cm) of the initial estimate, of steps 1–4, of the fitted
/// centre and of the shipped share; the signed last-step error in camera and object axes.
#[derive(Default)]
struct Rows {
    errors: Vec<[f64; 7]>,
    camera: Vec<Vector3<f64>>,
    object: Vec<Vector3<f64>>,
}

fn main() -> anyhow::Result<()> {
    let bag = std::env::args().nth(1).context("usage: centre_probe BAG")?;
    let priors = Priors::load_dir(&Priors::shipped_dir())?;
    let (_, gains) = load_network(Path::new("config/models/georef.safetensors"), &candle_core::Device::Cpu).map_err(anyhow::Error::msg)?;
    let refiner = probe::unaligned_refiner(priors.clone())?;
    let (frames, _) = frames_with_truth(Path::new(&bag))?;
    let options = RefineOptions::default();
    let mut by: BTreeMap<Category, Rows> = BTreeMap::new();
    for frame in &frames {
        for ((det, gt), net) in frame.detections.iter().zip(&frame.truth).zip(refiner.refine_batch(&frame.camera, &frame.detections, &options)) {
            let Ok(net) = net else { continue };
            let (c, truth) = (net.category, gt.estimate.translation);
            let err = |t: &Vector3<f64>| (t - truth).norm() * 100.0;
            let (tr, last) = (&net.trajectory, net.trajectory.last().context("a trajectory")?);
            let shapes = AlignPrior::of_category(&priors, c, gains.align_shapes.contains_key(&c)).context("a prior")?;
            let own = own_shape(priors.shapes(c), &gt.estimate.size).map(|k| k + 1);
            let kept: Vec<&AlignPrior> = shapes.iter().enumerate().filter(|(k, _)| Some(*k) != own).map(|(_, s)| s).collect();
            let margin = gains.align_shapes.get(&c).copied().unwrap_or(0.0);
            let fit = aligned_rotation_among(&AlignConfig::of_category(c), &kept, margin, &det.points, &last.rotation, &last.translation, &last.size);
            let centre = fit.map(|(_, a)| a.translation);
            let shipped = centre.map_or(last.translation, |t| last.translation + (t - last.translation) * gains.align_centre(c));
            let rows = by.entry(c).or_default();
            let step = |k: usize| tr.get(k).map_or(f64::NAN, |p| err(&p.translation));
            rows.errors.push([step(0), step(1), step(2), step(3), step(4), centre.map_or(f64::NAN, |t| err(&t)), err(&shipped)]);
            let d = (last.translation - truth) * 100.0;
            rows.camera.push(d);
            rows.object.push(gt.estimate.rotation.transpose() * d);
        }
    }
    println!("{bag}: within 2 cm, % (median error, cm); the network's last-step signed error (cm, median) in camera x/y/z and object x/y/z");
    println!("| class | n | initial | step 1 | step 2 | step 3 | step 4 | fitted centre | shipped share | camera | object |");
    println!("|---|---:|---|---|---|---|---|---|---|---|---|");
    for (c, rows) in &by {
        let col = |k: usize| {
            let v: Vec<f64> = rows.errors.iter().map(|e| e[k]).collect();
            let n = v.iter().filter(|x| x.is_finite()).count().max(1) as f64;
            format!("{:.1} ({:.2})", 100.0 * v.iter().filter(|x| **x < 2.0).count() as f64 / n, median(v))
        };
        let axes = |v: &[Vector3<f64>]| (0..3).map(|a| format!("{:+.2}", median(v.iter().map(|d| d[a]).collect()))).collect::<Vec<_>>().join(" / ");
        let share = if gains.align(*c) > 0.0 { format!("{} at {:.2}", col(6), gains.align_centre(*c)) } else { "–".into() };
        let fitted = if gains.align(*c) > 0.0 { col(5) } else { "–".into() };
        println!("| {c} | {} | {} | {} | {} | {} | {} | {fitted} | {share} | {} | {} |", rows.errors.len(), col(0), col(1), col(2), col(3), col(4), axes(&rows.camera), axes(&rows.object));
    }
    Ok(())
}
