//! What the final alignment costs per detection (`refine::align`): the objects of the
//! first frames of `bags/bench.mcap`, aligned from their ground-truth pose turned by 6°
//! and moved by 1 cm (about where the network's last step leaves them). Each sample
//! aligns eight objects with the category's settings (`AlignConfig::of_category`). The
//! fit at the network's size (no scale) is timed beside it for the A/B of session 19, and
//! the mugs' fit with the defaults (no taper, every prior point matched, 25 iterations)
//! for sessions 21 and 22.

use criterion::{criterion_group, criterion_main, Criterion};
use georef::calibrate::frames_with_truth;
use georef::geometry::Category;
use georef::priors::Priors;
use georef::refine::align::{aligned_rotation, AlignConfig, AlignPrior};
use nalgebra::{Point3, Rotation3, Vector3};
use std::path::Path;

fn bench(c: &mut Criterion) {
    let bag = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/bags/bench.mcap"));
    let (frames, _) = frames_with_truth(bag).expect("bags/bench.mcap");
    let priors = Priors::load_dir(&Priors::shipped_dir()).expect("the shipped priors");
    let off = Rotation3::from_axis_angle(&Vector3::y_axis(), 6f64.to_radians()).into_inner();
    for category in [Category::Mug, Category::Laptop, Category::Bottle] {
        let prior = AlignPrior::new(priors.get(category).expect("a prior"));
        let objects: Vec<(Vec<Point3<f32>>, _)> = frames
            .iter()
            .flat_map(|f| f.detections.iter().zip(&f.truth))
            .filter(|(d, _)| d.class == category.name())
            .take(8)
            .map(|(d, t)| (d.points.clone(), t.estimate))
            .collect();
        let mut configs = vec![("", AlignConfig::of_category(category)), (", fixed size", AlignConfig { estimate_scale: false, ..AlignConfig::default() })];
        if category == Category::Mug {
            configs.push((", defaults", AlignConfig::default()));
        }
        for (label, cfg) in &configs {
            c.bench_function(&format!("align 8 {category}s{label}"), |b| {
                b.iter(|| {
                    for (cloud, truth) in &objects {
                        let t = truth.translation + Vector3::new(0.01, 0.0, 0.0);
                        std::hint::black_box(aligned_rotation(cfg, &prior, cloud, &(off * truth.rotation), &t, &truth.size));
                    }
                })
            });
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
