//! The mug's twist search on the shipped model and the benchmark bag's mugs: with the
//! search the refiner ends no farther from the truth than the plain fit on the mugs
//! where the plain fit was right, puts at least as many within 5°, and turns the mug the
//! plain fit left with its handle elsewhere; other categories and tracked steps are
//! untouched.

use candle_core::Device;
use georef::calibrate::frames_with_truth;
use georef::eval::rotation_error_deg;
use georef::priors::Priors;
use georef::refine::gains::StepGains;
use georef::refine::{load_network, GeoRefRefiner, PoseRefiner, RefineOptions};
use std::collections::BTreeMap;
use std::path::Path;

fn shipped(file: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(file)
}

#[test]
fn the_twist_search_finds_handles_the_plain_fit_missed_and_keeps_the_rest() {
    let weights = shipped("config/models/georef.safetensors");
    let (network, gains) = load_network(&weights, &Device::Cpu).unwrap();
    assert!(gains.align_twist.contains_key(&georef::geometry::Category::Mug), "the shipped gains search the mug's turn: {gains:?}");
    let plain = StepGains { align_twist: BTreeMap::new(), ..gains.clone() };
    let mut refiner = GeoRefRefiner::new(network, Priors::load_dir(&Priors::shipped_dir()).unwrap(), Device::Cpu);
    let (frames, _) = frames_with_truth(&shipped("bags/bench.mcap")).unwrap();
    let (mut mugs, mut within, mut within_plain, mut gross, mut gross_plain) = (0, 0, 0, 0, 0);
    for frame in &frames {
        if !frame.detections.iter().any(|d| d.class == "mug") {
            continue;
        }
        for options in [RefineOptions::default(), RefineOptions { first_step: 2, ..RefineOptions::default() }] {
            let mut run = |g: &StepGains| {
                refiner.set_step_gains(g.clone());
                refiner.refine_batch(&frame.camera, &frame.detections, &options)
            };
            let (with, without) = (run(&gains), run(&plain));
            for (((det, gt), a), b) in frame.detections.iter().zip(&frame.truth).zip(&with).zip(&without) {
                let (a, b) = (a.as_ref().unwrap().trajectory.last().unwrap(), b.as_ref().unwrap().trajectory.last().unwrap());
                if det.class != "mug" || options.first_step != 1 {
                    assert_eq!(a, b, "{}: no search, the same pose", det.id);
                    continue;
                }
                let sym = gt.handle_visible == Some(false);
                let (ea, eb) = (rotation_error_deg(&a.rotation, &gt.estimate.rotation, sym), rotation_error_deg(&b.rotation, &gt.estimate.rotation, sym));
                mugs += 1;
                within += usize::from(ea <= 5.0);
                within_plain += usize::from(eb <= 5.0);
                gross += usize::from(ea > 25.0);
                gross_plain += usize::from(eb > 25.0);
                assert!(eb > 5.0 || ea <= 5.0, "{}: the search lost a right mug ({eb:.1}° → {ea:.1}°)", det.id);
            }
        }
    }
    assert!(mugs >= 40, "{mugs} mugs");
    assert!(within >= within_plain, "{within} within 5° against {within_plain} without the search");
    assert!(gross < gross_plain, "{gross} mugs off by more than 25° against {gross_plain} without the search");
}
