//! The box's growth on the shipped model and frames of the benchmark bag: a category the
//! gains name ends with the box the alignment left, grown to hold its observed points; a
//! category they do not name, and a tracked step, keep the box they had.

use candle_core::Device;
use georef::calibrate::frames_with_truth;
use georef::geometry::Category;
use georef::priors::Priors;
use georef::refine::gains::StepGains;
use georef::refine::{load_network, GeoRefRefiner, PoseRefiner, RefineOptions};
use std::collections::BTreeMap;
use std::path::Path;

fn shipped(file: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(file)
}

#[test]
fn a_named_category_ends_with_its_box_grown_to_hold_its_points() {
    let weights = shipped("config/models/georef.safetensors");
    let (network, gains) = load_network(&weights, &Device::Cpu).unwrap();
    assert!(!gains.extent.is_empty(), "the shipped gains grow some category's box: {gains:?}");
    let kept = StepGains { extent: BTreeMap::new(), ..gains.clone() };
    let mut refiner = GeoRefRefiner::new(network, Priors::load_dir(&Priors::shipped_dir()).unwrap(), Device::Cpu);
    let (frames, _) = frames_with_truth(&shipped("bags/bench.mcap")).unwrap();
    let (mut grown, mut named, mut other) = (0, 0, 0);
    for frame in frames.iter().take(12) {
        for options in [RefineOptions::default(), RefineOptions { first_step: 2, ..RefineOptions::default() }] {
            let mut run = |g: &StepGains| {
                refiner.set_step_gains(g.clone());
                refiner.refine_batch(&frame.camera, &frame.detections, &options)
            };
            let (with, without) = (run(&gains), run(&kept));
            for ((det, a), b) in frame.detections.iter().zip(&with).zip(&without) {
                let (a, b) = (a.as_ref().unwrap().trajectory.last().unwrap(), b.as_ref().unwrap().trajectory.last().unwrap());
                let category: Category = det.class.parse().unwrap();
                match gains.extent.get(&category) {
                    Some(extent) if options.first_step == 1 => {
                        assert_eq!(*a, extent.contain(&det.points, b), "{}", det.id);
                        assert_eq!(a.rotation, b.rotation, "{}: the growth keeps the rotation", det.id);
                        assert!((0..3).all(|i| a.size[i] >= b.size[i]), "{}: a box is never shrunk", det.id);
                        // Of the points within the gate about the box before, no more than
                        // the quantile lies beyond either face of the grown box per axis.
                        let inverse = b.rotation.transpose();
                        let (centre, half) = (inverse * (a.translation - b.translation), a.size / 2.0);
                        let local: Vec<_> = det
                            .points
                            .iter()
                            .map(|p| inverse * (p.coords.cast::<f64>() - b.translation))
                            .filter(|o| (0..3).all(|i| o[i].abs() < b.size[i] / 2.0 * extent.gate))
                            .collect();
                        for i in 0..3 {
                            let beyond = local.iter().filter(|o| (o[i] - centre[i]).abs() > half[i] + 1e-6).count();
                            assert!(beyond as f64 <= 2.0 * extent.quantile * local.len() as f64 + 2.0, "{}: {beyond} of {} points beyond axis {i}", det.id, local.len());
                        }
                        named += 1;
                        grown += usize::from(a.size != b.size);
                    }
                    _ => {
                        assert_eq!(a, b, "{}: not named or tracked, the box is kept", det.id);
                        other += 1;
                    }
                }
            }
        }
    }
    assert!(named > 0 && other > 0, "{named} named, {other} others");
    assert!(grown > 0, "no box of {named} grew");
}
