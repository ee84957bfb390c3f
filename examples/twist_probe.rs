//! What the twist search ([`georef::refine::align::twist_alternative`]) does to a bag's
//! mugs: per mug, the network's last rotation is fitted to the prior as the refiner fits
//! it, from the network's rotation alone and with the search, and the probe prints the
//! share of mugs within 5° and the count of gross errors (over 25°) for the plain fit and
//! for the search kept at each margin of [`georef::calibrate::TWIST_MARGINS`], then what a
//! search that always picked the better of the two by the ground truth would reach (an
//! upper bound no refiner can use). Errors are of the whole fitted turn, as
//! docs/training.md ("Session 26") reports them.
//!
//! ```sh
//! cargo run --release --example twist_probe -- runs/val-train-novel.mcap
//! ```

use anyhow::Context;
use georef::calibrate::{frames_with_truth, TWIST_MARGINS};
use georef::eval::rotation_error_deg;
use georef::geometry::Category;
use georef::priors::Priors;
use georef::refine::align::{aligned_rotation, chosen_fit, twist_alternative, AlignConfig, AlignPrior};
use georef::refine::{PoseRefiner, RefineOptions};
use std::path::Path;

mod probe;

fn main() -> anyhow::Result<()> {
    let bag = std::env::args().nth(1).context("usage: twist_probe BAG")?;
    let priors = Priors::load_dir(&Priors::shipped_dir())?;
    let prior = AlignPrior::new(priors.get(Category::Mug).context("a mug prior")?);
    let refiner = probe::unaligned_refiner(priors)?;
    let (frames, _) = frames_with_truth(Path::new(&bag))?;
    let cfg = AlignConfig::of_category(Category::Mug);
    // Per mug: the plain fit's error and cost, and the search's (None: no fit).
    let mut mugs = Vec::new();
    for frame in &frames {
        let nets = refiner.refine_batch(&frame.camera, &frame.detections, &RefineOptions::default());
        for ((det, gt), net) in frame.detections.iter().zip(&frame.truth).zip(nets) {
            let Ok(net) = net else { continue };
            if net.category != Category::Mug {
                continue;
            }
            let last = net.trajectory.last().context("a trajectory")?;
            let sym = gt.handle_visible == Some(false);
            let err = |r: &nalgebra::Matrix3<f64>| rotation_error_deg(r, &gt.estimate.rotation, sym);
            let plain = aligned_rotation(&cfg, &prior, &det.points, &last.rotation, &last.translation, &last.size);
            let alternative = twist_alternative(&cfg, &prior, &det.points, &last.rotation, &last.translation, &last.size);
            let kept: Vec<f64> = TWIST_MARGINS
                .iter()
                .map(|m| chosen_fit(plain, alternative, *m).map_or(err(&last.rotation), |(_, a)| err(&a.rotation)))
                .collect();
            let plain = plain.map_or(err(&last.rotation), |a| err(&a.rotation));
            let best = alternative.map_or(plain, |(_, a)| plain.min(err(&a.rotation)));
            mugs.push((plain, kept, best));
        }
    }
    let n = mugs.len().max(1) as f64;
    let within = |v: &mut dyn Iterator<Item = f64>| v.filter(|e| *e <= 5.0).count() as f64 / n * 100.0;
    let gross = |v: &mut dyn Iterator<Item = f64>| v.filter(|e| *e > 25.0).count();
    println!("{bag}: {} mugs; within 5° (gross errors over 25°)", mugs.len());
    println!("  plain fit      {:5.1} % ({})", within(&mut mugs.iter().map(|m| m.0)), gross(&mut mugs.iter().map(|m| m.0)));
    for (k, m) in TWIST_MARGINS.iter().enumerate() {
        println!("  margin {m:<7} {:5.1} % ({})", within(&mut mugs.iter().map(|x| x.1[k])), gross(&mut mugs.iter().map(|x| x.1[k])));
    }
    println!("  better of two  {:5.1} % ({})", within(&mut mugs.iter().map(|m| m.2)), gross(&mut mugs.iter().map(|m| m.2)));
    Ok(())
}
