//! Synthetic data speed: a full frame (what training draws on the fly), one object's
//! view (`observe`), and the ICP baseline on one frame's detections.

use criterion::{criterion_group, criterion_main, Criterion};
use georef::geometry::Camera;
use georef::icp::{IcpConfig, IcpRefiner};
use georef::priors::Priors;
use georef::refine::{Detection, PoseRefiner, RefineOptions};
use georef::synth::{observe, ModelLibrary, SceneConfig, SceneGenerator, SensorNoise, Split};
use nalgebra::{Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let lib = ModelLibrary::load(&ModelLibrary::default_dir()).expect("the shared models");
    let gen = SceneGenerator::new(&lib, SceneConfig { split: Split::Train, seed: 3, ..SceneConfig::default() }).unwrap();
    let mut i = 0u64;
    c.bench_function("synth frame (3-6 objects, 640x480, default noise)", |b| {
        b.iter(|| {
            i += 1;
            black_box(gen.frame(i % 64))
        })
    });
    let models = lib.split(Split::Train);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut k = 0usize;
    c.bench_function("synth observe (one object at 0.5-0.8 m)", |b| {
        b.iter(|| {
            k += 1;
            let r = Rotation3::from_euler_angles(-0.8, 0.37 * k as f64, 0.1).into_inner();
            let t = Vector3::new(0.0, 0.0, 0.5 + 0.3 * ((k % 10) as f64 / 10.0));
            black_box(observe(models[k % models.len()], &r, &t, &Camera::REAL275, &SensorNoise::default(), 1024, &mut rng))
        })
    });
    let icp = IcpRefiner::new(&Priors::load_dir(&Priors::shipped_dir()).unwrap(), IcpConfig::default());
    let frame = gen.frame(5);
    let dets: Vec<Detection> = frame
        .objects
        .iter()
        .enumerate()
        .map(|(j, o)| Detection {
            id: j.to_string(),
            class: o.category.name().into(),
            initial: o.initial,
            points: o.points.clone(),
        })
        .collect();
    let mut group = c.benchmark_group("icp");
    group.sample_size(10);
    group.bench_function(format!("icp frame of {} detections, 4 steps x 10 iterations", dets.len()), |b| {
        b.iter(|| black_box(icp.refine_batch(&frame.camera, &dets, &RefineOptions::default())))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
