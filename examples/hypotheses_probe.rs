//! Would several starting rotations help? Each detection of the given categories is also
//! refined from its initial rotation turned about the object's y axis by ±δ, ±2δ, …; the
//! probe reports, per category, the share within 5° (and 5°2cm) for the plain start,
//! for the hypothesis whose final estimate fits the observed points best, and for the
//! best hypothesis by the ground truth (an upper bound no refiner can use).
//!
//! ```sh
//! cargo run --release --example hypotheses_probe -- BAG [DELTA_DEG] [PER_SIDE]
//! ```

use anyhow::Context;
use georef::calibrate::frames_with_truth;
use georef::eval::rotation_error_deg;
use georef::geometry::{Category, PoseEstimate};
use georef::priors::Priors;
use georef::refine::{load_network, Detection, GeoRefRefiner, PoseRefiner, RefineOptions};
use nalgebra::{Rotation3, Vector3};
use std::collections::BTreeMap;
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let bag = PathBuf::from(args.next().context("usage: hypotheses_probe BAG [DELTA_DEG] [PER_SIDE]")?);
    let delta: f64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(30.0);
    let per_side: i32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1);
    let weights = PathBuf::from("config/models/georef.safetensors");
    let device = candle_core::Device::Cpu;
    let (network, gains) = load_network(&weights, &device).map_err(anyhow::Error::msg)?;
    let refiner = GeoRefRefiner::new(network, Priors::load_dir(&Priors::shipped_dir())?, device).with_step_gains(gains);
    let (frames, _) = frames_with_truth(&bag)?;
    let offsets: Vec<f64> = (-per_side..=per_side).map(|k| k as f64 * delta).collect();
    // category → (plain, by fit, oracle) counts within 5°, within 5°2cm, n
    let mut tally: BTreeMap<String, [usize; 7]> = BTreeMap::new();
    let options = RefineOptions::default();
    for frame in &frames {
        let mut dets: Vec<Detection> = Vec::new();
        let mut owner: Vec<(usize, f64)> = Vec::new();
        for (i, d) in frame.detections.iter().enumerate() {
            let cat: Category = d.class.parse()?;
            let offs: &[f64] = if cat.is_y_symmetric() { &[0.0] } else { &offsets };
            for &o in offs {
                let turn = Rotation3::from_axis_angle(&Vector3::y_axis(), o.to_radians()).into_inner();
                let initial = PoseEstimate { rotation: d.initial.rotation * turn, ..d.initial };
                dets.push(Detection { initial, ..d.clone() });
                owner.push((i, o));
            }
        }
        let results = refiner.refine_batch(&frame.camera, &dets, &options);
        for (i, gt) in frame.truth.iter().enumerate() {
            let sym = gt.class != "mug" && gt.class.parse::<Category>()?.is_y_symmetric() || (gt.class == "mug" && gt.handle_visible == Some(false));
            let mut hyps = Vec::new();
            for (r, &(j, o)) in results.iter().zip(&owner) {
                if j != i {
                    continue;
                }
                let Ok(r) = r else { continue };
                let last = r.trajectory.last().unwrap();
                let rot = rotation_error_deg(&last.rotation, &gt.estimate.rotation, sym);
                let t = (last.translation - gt.estimate.translation).norm() * 100.0;
                let fit = *r.fit.last().unwrap();
                hyps.push((o, rot, t, fit.inlier_fraction, fit.mean_distance_m));
            }
            let Some(plain) = hyps.iter().find(|h| h.0 == 0.0).copied() else { continue };
            let by_fit = hyps
                .iter()
                .copied()
                .max_by(|a, b| a.3.total_cmp(&b.3).then(b.4.total_cmp(&a.4)))
                .unwrap();
            let oracle = hyps.iter().copied().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
            let class = match (gt.class.as_str(), gt.handle_visible) {
                ("mug", Some(false)) => "mug (hidden)".to_string(),
                (c, _) => c.to_string(),
            };
            let e = tally.entry(class).or_default();
            e[0] += usize::from(plain.1 < 5.0);
            e[1] += usize::from(by_fit.1 < 5.0);
            e[2] += usize::from(oracle.1 < 5.0);
            e[3] += usize::from(plain.1 < 5.0 && plain.2 < 2.0);
            e[4] += usize::from(by_fit.1 < 5.0 && by_fit.2 < 2.0);
            e[5] += usize::from(oracle.1 < 5.0 && oracle.2 < 2.0);
            e[6] += 1;
        }
    }
    println!("offsets {offsets:?} (degrees about the object's y axis)");
    println!("{:<14} {:>4}  {:>22}  {:>22}", "class", "n", "5°: plain/fit/oracle", "5°2cm: plain/fit/oracle");
    for (c, e) in &tally {
        let p = |k: usize| 100.0 * e[k] as f64 / e[6] as f64;
        println!("{:<14} {:>4}  {:>6.1} {:>6.1} {:>6.1}   {:>6.1} {:>6.1} {:>6.1}", c, e[6], p(0), p(1), p(2), p(3), p(4), p(5));
    }
    Ok(())
}
