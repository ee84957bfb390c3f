//! NOCS metrics over a REAL275-sized test set: 3000 frames of 6 detections each.
//!
//! Half the frames hold one object per category, half random categories (so several
//! objects of one class meet in the matching); predictions are the ground truth with
//! a few degrees, centimetres and per cent of noise. The symmetric IoU (20 turns per
//! pair) is the hot spot.

use criterion::{criterion_group, criterion_main, Criterion};
use georef::eval::{evaluate, FrameEval, GroundTruth, Prediction};
use georef::geometry::{Category, PoseEstimate};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn frames(n: usize) -> Vec<FrameEval> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let noise = Normal::new(0.0, 1.0).unwrap();
    (0..n)
        .map(|f| {
            let mut gt = Vec::new();
            let mut pred = Vec::new();
            for k in 0..6 {
                let category = if f % 2 == 0 {
                    Category::ALL[k]
                } else {
                    Category::ALL[rng.random_range(0..6)]
                };
                let rotation = Rotation3::from_euler_angles(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                );
                let translation = Vector3::new(
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(0.6..1.2),
                );
                let size = Vector3::from_fn(|_, _| rng.random_range(0.05..0.3));
                let truth = PoseEstimate {
                    rotation: *rotation.matrix(),
                    translation,
                    size,
                };
                gt.push(GroundTruth {
                    category,
                    pose: truth,
                    handle_visible: rng.random_bool(0.5),
                });
                let mut jitter = || noise.sample(&mut rng);
                let turn =
                    Rotation3::from_scaled_axis(Vector3::new(jitter(), jitter(), jitter()) * 0.08);
                let estimate = PoseEstimate {
                    rotation: *(rotation * turn).matrix(),
                    translation: translation + Vector3::new(jitter(), jitter(), jitter()) * 0.02,
                    size: size * (1.0 + 0.1 * jitter()),
                };
                pred.push(Prediction {
                    category,
                    pose: estimate,
                    score: rng.random_range(0.0..1.0),
                });
            }
            FrameEval {
                id: f.to_string(),
                gt,
                pred,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let set = frames(3000);
    let mut group = c.benchmark_group("eval");
    group.sample_size(10);
    group.bench_function("evaluate_3000x6", |b| b.iter(|| evaluate(&set)));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
