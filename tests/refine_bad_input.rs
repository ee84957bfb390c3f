//! Bad input to the GeoReF refiner: each bad detection fails alone with a status and
//! a reason, the good ones of the same batch still refine (and exactly as they would
//! alone), and results are reproducible by seed.

use candle_core::Device;
use georef::geometry::{Camera, Category, PoseEstimate};
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::refine::{Detection, GeoRefRefiner, PoseRefiner, RefineError, RefineOptions, Refinement, SampledInput};
use georef::status::StatusCode;
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

const WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/georef_parity/weights.safetensors");

fn refiner() -> GeoRefRefiner {
    let cfg = Config::paper();
    let model = GeoRef::load(&cfg, std::path::Path::new(WEIGHTS), &Device::Cpu).unwrap();
    GeoRefRefiner::new(model, Priors::load_dir(&Priors::shipped_dir()).unwrap(), Device::Cpu)
}

fn pose() -> PoseEstimate {
    PoseEstimate {
        rotation: Rotation3::from_euler_angles(0.2, -0.4, 0.1).into_inner(),
        translation: Vector3::new(0.05, -0.02, 0.75),
        size: Vector3::new(0.1, 0.15, 0.1),
    }
}

/// A mug-sized cloud around the pose: the posed mean shape.
fn cloud(priors: &Priors, p: &PoseEstimate) -> Vec<Point3<f32>> {
    priors
        .get(Category::Mug)
        .unwrap()
        .iter()
        .map(|q| Point3::from(p.rotation * p.size.component_mul(&q.cast::<f64>()) + p.translation).cast::<f32>())
        .collect()
}

fn detection(id: &str, class: &str, initial: PoseEstimate, points: Vec<Point3<f32>>) -> Detection {
    Detection { id: id.into(), class: class.into(), initial, points }
}

fn err(r: &Result<Refinement, RefineError>) -> &RefineError {
    r.as_ref().err().unwrap_or_else(|| panic!("expected a failure, got {:?}", r.as_ref().ok().map(|x| &x.id)))
}

#[test]
fn bad_detections_fail_alone_with_a_reason() {
    let refiner = refiner();
    let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
    let good = pose();
    let pts = cloud(&priors, &good);

    let mut with_nans = pts.clone();
    with_nans.extend([Point3::new(f32::NAN, 0.0, 0.5), Point3::new(0.0, f32::INFINITY, 0.5), Point3::new(0.1, 0.1, f32::NEG_INFINITY)]);
    let mut nearly = good;
    nearly.rotation[(0, 0)] += 0.01;
    let with = |f: &dyn Fn(&mut PoseEstimate)| {
        let mut p = good;
        f(&mut p);
        p
    };
    let dets = vec![
        detection("good", "mug", good, pts.clone()),
        detection("empty", "mug", good, vec![]),
        detection("nans", "mug", good, with_nans),
        detection("all-nan", "mug", good, vec![Point3::new(f32::NAN, 1.0, 1.0); 20]),
        detection("teapot", "teapot", good, pts.clone()),
        detection("nearly-orthonormal", "Mug", nearly, pts.clone()),
        detection("scaled-rotation", "mug", with(&|p| p.rotation *= 2.0), pts.clone()),
        detection("reflection", "mug", with(&|p| p.rotation = -p.rotation), pts.clone()),
        detection("nan-rotation", "mug", with(&|p| p.rotation[(1, 2)] = f64::NAN), pts.clone()),
        detection("zero-size", "mug", with(&|p| p.size.y = 0.0), pts.clone()),
        detection("negative-size", "mug", with(&|p| p.size.x = -0.1), pts.clone()),
        detection("nan-size", "mug", with(&|p| p.size.z = f64::NAN), pts.clone()),
        detection("behind", "mug", with(&|p| p.translation.z = -0.5), pts.clone()),
        detection("inf-translation", "mug", with(&|p| p.translation.x = f64::INFINITY), pts.clone()),
    ];
    let out = refiner.refine_batch(&Camera::REAL275, &dets, &RefineOptions::default());
    assert_eq!(out.len(), dets.len());

    let ok = |i: usize| out[i].as_ref().unwrap_or_else(|e| panic!("{}: {e}", dets[i].id));
    let good_out = ok(0);
    assert_eq!(good_out.trajectory.len(), 5);
    assert_eq!((good_out.points_in, good_out.points_dropped), (1024, 0));
    assert_eq!(good_out.category, Category::Mug);

    let nans = ok(2);
    assert_eq!((nans.points_in, nans.points_dropped), (1027, 3));
    assert!(nans.trajectory.iter().all(|p| p.translation.iter().all(|c| c.is_finite())));

    let repaired = ok(5);
    let r0 = repaired.trajectory[0].rotation;
    assert!((r0.transpose() * r0 - Matrix3::identity()).amax() < 1e-12, "re-orthonormalized");
    assert!((r0.determinant() - 1.0).abs() < 1e-12);

    let expect = [
        (1, StatusCode::EmptyCloud, "empty"),
        (3, StatusCode::EmptyCloud, "non-finite"),
        (4, StatusCode::UnknownClass, "teapot"),
        (6, StatusCode::BadPose, "orthonormal"),
        (7, StatusCode::BadPose, "determinant"),
        (8, StatusCode::BadPose, "non-finite"),
        (9, StatusCode::BadSize, "size"),
        (10, StatusCode::BadSize, "size"),
        (11, StatusCode::BadSize, "size"),
        (12, StatusCode::BadPose, "depth"),
        (13, StatusCode::BadPose, "translation"),
    ];
    for (i, code, word) in expect {
        let e = err(&out[i]);
        assert_eq!(e.id, dets[i].id);
        assert_eq!(e.code, code, "{}: {}", dets[i].id, e.reason);
        assert!(e.reason.contains(word), "{}: {:?} lacks {word:?}", dets[i].id, e.reason);
    }

    // The good detection refines in the crowded batch exactly as it does alone.
    let alone = refiner.refine_batch(&Camera::REAL275, &dets[..1], &RefineOptions::default());
    let alone = alone[0].as_ref().unwrap();
    for (a, b) in alone.trajectory.iter().zip(&good_out.trajectory) {
        assert!((a.rotation - b.rotation).amax() < 1e-5);
        assert!((a.translation - b.translation).amax() < 1e-6);
        assert!((a.size - b.size).amax() < 1e-6);
    }
}

#[test]
fn unloaded_prior_is_an_unknown_class() {
    let cfg = Config::paper();
    let model = GeoRef::load(&cfg, std::path::Path::new(WEIGHTS), &Device::Cpu).unwrap();
    let refiner = GeoRefRefiner::new(model, Priors::empty(), Device::Cpu);
    let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
    let out = refiner.refine_batch(&Camera::REAL275, &[detection("m", "mug", pose(), cloud(&priors, &pose()))], &RefineOptions::default());
    let e = err(&out[0]);
    assert_eq!(e.code, StatusCode::UnknownClass);
    assert!(e.reason.contains("no prior"), "{}", e.reason);

    // Loaded at run time through the shared refiner, the prior is used from the next call;
    // a bad replacement is refused and the loaded one kept.
    refiner.set_prior(Category::Mug, &Priors::shipped_dir().join("mug.ply")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.ply");
    std::fs::write(&bad, b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n").unwrap();
    assert!(refiner.set_prior(Category::Mug, &bad).is_err());
    assert_eq!(refiner.priors().get(Category::Mug).map(<[_]>::len), Some(1024));
    let det = detection("m", "mug", pose(), cloud(&priors, &pose()));
    let out = refiner.refine_batch(&Camera::REAL275, &[det], &RefineOptions { iterations: 1, seed: 0, first_step: 1 });
    assert!(out[0].is_ok(), "{:?}", out[0].as_ref().err());
}

#[test]
fn results_are_reproducible_by_seed() {
    let refiner = refiner();
    let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
    let p = pose();
    // 1024 points in the ball: the 512 drawn depend on the seed.
    let dets = vec![detection("a", "mug", p, cloud(&priors, &p)), detection("b", "mug", p, cloud(&priors, &p))];
    let run = |seed| {
        refiner
            .refine_batch(&Camera::REAL275, &dets, &RefineOptions { iterations: 2, seed, first_step: 1 })
            .into_iter()
            .map(|r| r.unwrap().trajectory)
            .collect::<Vec<_>>()
    };
    let first = run(5);
    assert_eq!(first[0].len(), 3);
    assert_eq!(first, run(5), "same seed, same result");
    assert_ne!(first, run(6), "another seed samples other points");
    assert_ne!(first[0], first[1], "two detections draw different samples");
}

#[test]
fn zero_iterations_return_the_sanitized_initial_estimate() {
    let refiner = refiner();
    let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
    let out = refiner.refine_batch(
        &Camera::REAL275,
        &[detection("m", "mug", pose(), cloud(&priors, &pose()))],
        &RefineOptions { iterations: 0, seed: 0, first_step: 1 },
    );
    let t = &out[0].as_ref().unwrap().trajectory;
    assert_eq!(t.len(), 1);
    assert!((t[0].translation - pose().translation).amax() < 1e-15);
}

#[test]
fn degenerate_network_results_fail_that_detection_only() {
    let refiner = refiner();
    let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
    let p = pose();
    let observed: Vec<Vector3<f32>> = cloud(&priors, &p).iter().take(512).map(|q| q.coords).collect();
    let prior = priors.get(Category::Mug).unwrap()[..512].to_vec();
    let input = |id: &str, initial: PoseEstimate| SampledInput {
        id: id.into(),
        observed: observed.clone(),
        prior: prior.clone(),
        initial,
        fx: Camera::REAL275.fx,
        fy: Camera::REAL275.fy,
    };
    // Find the size component the network shrinks, then start it smaller than the
    // shrink: the size update then goes non-positive.
    let probe = refiner.refine_sampled(&[input("probe", p)], 1).remove(0).unwrap();
    let ds = probe.heads[0].ds;
    let (axis, shrink) = (0..3).map(|k| (k, ds[k])).min_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    assert!(shrink < 0.0, "the fixture weights shrink some axis: {ds:?}");
    let mut tiny = p;
    tiny.size[axis] = f64::from(-shrink) * 1e-3;
    let mut no_focal = input("no-focal", p);
    no_focal.fx = 0.0;
    let mut short = input("short", p);
    short.observed.truncate(100);
    let out = refiner.refine_sampled(&[input("fine", p), input("tiny", tiny), input("fine2", p), no_focal, short], 4);
    assert!(out[0].is_ok() && out[2].is_ok());
    let e = out[1].as_ref().unwrap_err();
    assert_eq!(e.code, StatusCode::Internal);
    assert!(e.reason.contains("size update"), "{}", e.reason);
    assert_eq!(out[3].as_ref().unwrap_err().code, StatusCode::NoCameraInfo);
    let e = out[4].as_ref().unwrap_err();
    assert!(e.reason.contains("expected 512 observed"), "{}", e.reason);
}
