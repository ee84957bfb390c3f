//! The final alignment's centre share on the shipped model and a frame of the benchmark
//! bag: an aligned category's refined translation is the network's moved by its share of
//! the shift to the fitted centre, its rotation is what the turn alone gives, and a
//! category without a share keeps the network's translation.

use candle_core::Device;
use georef::calibrate::frames_with_truth;
use georef::geometry::Category;
use georef::priors::Priors;
use georef::refine::align::{aligned_rotation_among, AlignConfig, AlignPrior};
use georef::refine::gains::StepGains;
use georef::refine::{load_network, GeoRefRefiner, PoseRefiner, RefineOptions};
use std::collections::BTreeMap;
use std::path::Path;

fn shipped(file: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(file)
}

#[test]
fn an_aligned_category_moves_by_its_share_of_the_fitted_centre() {
    let weights = shipped("config/models/georef.safetensors");
    let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
    let (network, gains) = load_network(&weights, &Device::Cpu).unwrap();
    // The box's growth after the alignment moves centres too (tests/extent.rs).
    let gains = StepGains { extent: BTreeMap::new(), ..gains };
    let share = gains.align_centre(Category::Laptop);
    assert!(share > 0.0 && gains.align(Category::Laptop) > 0.0, "the shipped gains move a laptop's centre: {gains:?}");
    assert_eq!(gains.align_centre(Category::Bottle), 0.0);
    // One refiner, its gains switched between the three runs.
    let mut refiner = GeoRefRefiner::new(network, priors.clone(), Device::Cpu);
    let no_centre = StepGains { align_centre: BTreeMap::new(), ..gains.clone() };
    let unaligned = StepGains { align: BTreeMap::new(), align_shapes: BTreeMap::new(), ..no_centre.clone() };

    let (frames, _) = frames_with_truth(&shipped("bags/bench.mcap")).unwrap();
    let frame = frames
        .iter()
        .find(|f| {
            let classes: Vec<&str> = f.detections.iter().map(|d| d.class.as_str()).collect();
            classes.contains(&"laptop") && classes.contains(&"bottle")
        })
        .expect("a frame with a laptop and a bottle");
    let options = RefineOptions::default();
    let mut run = |g: &StepGains| {
        refiner.set_step_gains(g.clone());
        refiner.refine_batch(&frame.camera, &frame.detections, &options)
    };
    let (with, without, net) = (run(&gains), run(&no_centre), run(&unaligned));
    let mut moved = 0;
    for (((det, a), b), n) in frame.detections.iter().zip(&with).zip(&without).zip(&net) {
        let (a, b, n) = (a.as_ref().unwrap(), b.as_ref().unwrap(), n.as_ref().unwrap());
        let (a, b, n) = (a.trajectory.last().unwrap(), b.trajectory.last().unwrap(), n.trajectory.last().unwrap());
        assert_eq!(a.rotation, b.rotation, "{}: the centre share leaves the rotation", det.id);
        assert_eq!(b.translation, n.translation, "{}: without a share the network's translation is kept", det.id);
        let category: Category = det.class.parse().unwrap();
        if category != Category::Laptop {
            if gains.align_centre(category) == 0.0 {
                assert_eq!(a.translation, n.translation, "{}", det.id);
            }
            continue;
        }
        let shapes = AlignPrior::of_category(&priors, category, gains.align_shapes.contains_key(&category)).unwrap();
        let shapes: Vec<&AlignPrior> = shapes.iter().collect();
        let margin = gains.align_shapes[&category];
        let (_, fit) = aligned_rotation_among(&AlignConfig::of_category(category), &shapes, margin, &det.points, &n.rotation, &n.translation, &n.size)
            .expect("a laptop's points give a fit");
        let want = n.translation + (fit.translation - n.translation) * share;
        assert!((a.translation - want).norm() < 1e-12, "{}: {:?} against {want:?}", det.id, a.translation);
        assert!((a.translation - n.translation).norm() > 1e-4, "{}: the fit moved the centre", det.id);
        moved += 1;
    }
    assert!(moved > 0);
}
