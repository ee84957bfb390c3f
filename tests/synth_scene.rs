//! The scene generator against the real REAL275 models: determinism, the split, and
//! the consistency of clouds, ground truth and noise with the posed models.

use georef::geometry::{Camera, Category};
use georef::synth::noise::InitNoise;
use georef::synth::{observe, ModelLibrary, ObjectModel, SceneConfig, SceneError, SceneGenerator, SensorNoise, Split};
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::OnceLock;

fn library() -> &'static ModelLibrary {
    static LIB: OnceLock<ModelLibrary> = OnceLock::new();
    LIB.get_or_init(|| {
        ModelLibrary::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/nocs_models").as_ref()).unwrap()
    })
}

/// Distance from `x` (camera frame) to the nearest posed model point, and that point's index.
fn nearest_model_point(m: &ObjectModel, r: &Matrix3<f64>, t: &Vector3<f64>, x: &Point3<f32>) -> (f64, usize) {
    m.surfels.points
        .iter()
        .enumerate()
        .map(|(i, p)| ((r * p.cast::<f64>() + t - x.coords.cast::<f64>()).norm(), i))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap()
}

#[test]
fn the_library_holds_18_train_and_18_test_instances_at_metric_size() {
    let lib = library();
    assert_eq!(lib.split(Split::Train).len(), 18);
    assert_eq!(lib.split(Split::Test).len(), 18);
    for m in lib.models() {
        // size_m is the box 2·max|p| of the metric points, to a millimetre.
        for a in 0..3 {
            let ext = 2.0 * m.surfels.points.iter().map(|p| p[a].abs()).fold(0.0f32, f32::max) as f64;
            assert!((ext / m.size[a] - 1.0).abs() < 0.02, "{} axis {a}: {ext} vs {}", m.name, m.size[a]);
        }
        assert_eq!(m.handle.iter().any(|&h| h), m.category == Category::Mug, "{}", m.name);
    }
}

#[test]
fn the_same_seed_gives_the_same_frames_and_another_seed_others() {
    let lib = library();
    let cfg = SceneConfig { seed: 11, ..SceneConfig::default() };
    let a = SceneGenerator::new(lib, cfg.clone()).unwrap();
    let b = SceneGenerator::new(lib, cfg.clone()).unwrap();
    // Frames are independent of the order they are generated in.
    let f3 = a.frame(3);
    let same = |x: &georef::synth::Frame, y: &georef::synth::Frame| {
        x.objects == y.objects && x.depth.iter().map(|d| d.to_bits()).eq(y.depth.iter().map(|d| d.to_bits()))
    };
    assert!(same(&a.frame(2), &b.frame(2)));
    assert!(same(&f3, &b.frame(3)));
    assert!(!f3.objects.is_empty());
    let c = SceneGenerator::new(lib, SceneConfig { seed: 12, ..cfg }).unwrap();
    assert!(c.frame(3).objects != f3.objects);
}

#[test]
fn frames_respect_the_split_and_the_configured_ranges() {
    let lib = library();
    for split in [Split::Train, Split::Test] {
        let g = SceneGenerator::new(lib, SceneConfig { split, seed: 5, ..SceneConfig::default() }).unwrap();
        let mut total = 0;
        for i in 0..6 {
            let f = g.frame(i);
            assert!(f.objects.len() <= 6);
            for o in &f.objects {
                total += 1;
                let m = lib.get(&o.instance).unwrap();
                assert_eq!(m.split, split, "{} in a {split} frame", o.instance);
                assert_eq!(m.category, o.category);
                assert_eq!(o.gt.size, m.size);
                let d = o.gt.translation.norm();
                assert!((0.4..=1.2).contains(&d), "distance {d}");
                assert!((50..=2000).contains(&o.points.len()), "{} points", o.points.len());
                assert_eq!(o.handle_visible.is_some(), o.category == Category::Mug);
                // The object's y axis is the table normal: every object is upright.
                assert!((o.gt.rotation.determinant() - 1.0).abs() < 1e-9);
            }
        }
        assert!(total >= 15, "only {total} objects in 6 frames");
    }
}

#[test]
fn a_noise_free_cloud_lies_on_the_posed_model_surface() {
    let lib = library();
    let g = SceneGenerator::new(lib, SceneConfig::noise_free(Split::Test, 3)).unwrap();
    let mut checked = 0;
    for i in 0..3 {
        let f = g.frame(i);
        assert!(f.objects.iter().all(|o| o.initial == o.gt));
        for o in &f.objects {
            let m = lib.get(&o.instance).unwrap();
            let r_max = m.surfels.spacing.iter().cloned().fold(0.0f32, f32::max) as f64;
            let mut off_plane = Vec::new();
            for x in &o.points {
                let (d, j) = nearest_model_point(m, &o.gt.rotation, &o.gt.translation, x);
                // On a disc of radius r around a model point (plus the depth blending).
                assert!(d <= r_max * 1.15 + 1e-4, "{}: a point {d} m from the model", o.instance);
                let n = o.gt.rotation * m.surfels.normals[j].cast::<f64>();
                let p = o.gt.rotation * m.surfels.points[j].cast::<f64>() + o.gt.translation;
                off_plane.push(n.dot(&(x.coords.cast::<f64>() - p)).abs());
            }
            off_plane.sort_by(f64::total_cmp);
            let median = off_plane[off_plane.len() / 2];
            assert!(median < 0.0015, "{}: median distance to the tangent planes {median}", o.instance);
            checked += 1;
        }
    }
    assert!(checked >= 8);
}

#[test]
fn perturbed_masks_bring_table_and_neighbour_outliers_and_noise_shows() {
    let lib = library();
    let g = SceneGenerator::new(lib, SceneConfig { seed: 9, ..SceneConfig::default() }).unwrap();
    let (mut far, mut all) = (0usize, 0usize);
    for i in 0..4 {
        for o in &g.frame(i).objects {
            let m = lib.get(&o.instance).unwrap();
            for x in &o.points {
                all += 1;
                if nearest_model_point(m, &o.gt.rotation, &o.gt.translation, x).0 > 0.02 {
                    far += 1;
                }
            }
        }
    }
    let frac = far as f64 / all as f64;
    assert!((0.005..0.3).contains(&frac), "outlier fraction {frac}");
}

#[test]
fn mug_handle_visibility_follows_the_view() {
    let lib = library();
    let mug = lib.get("mug_brown_starbucks").unwrap();
    let t = Vector3::new(0.0, 0.0, 0.7);
    // Object x (the handle) towards the camera (-z), then away from it (+z).
    let towards = Matrix3::from_columns(&[-Vector3::z(), Vector3::y(), Vector3::x()]);
    let away = Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI).matrix() * towards;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let seen = observe(mug, &towards, &t, &Camera::REAL275, &SensorNoise::none(), 4000, &mut rng);
    let hidden = observe(mug, &away, &t, &Camera::REAL275, &SensorNoise::none(), 4000, &mut rng);
    assert_eq!(seen.handle_visible, Some(true));
    assert_eq!(hidden.handle_visible, Some(false));
    assert!(seen.points.len() > 500 && hidden.points.len() > 500);
    // Behind the camera nothing is seen.
    let behind = observe(mug, &towards, &-t, &Camera::REAL275, &SensorNoise::none(), 4000, &mut rng);
    assert!(behind.points.is_empty());
    let bottle = lib.get("bottle_shampoo").unwrap();
    assert_eq!(observe(bottle, &towards, &t, &Camera::REAL275, &SensorNoise::none(), 10, &mut rng).handle_visible, None);
}

#[test]
fn observed_points_are_the_posed_models_visible_surface_with_sensor_noise() {
    let lib = library();
    let can = lib.get("can_green").unwrap();
    let r = Rotation3::from_euler_angles(-0.6, 0.3, 0.1).into_inner();
    let t = Vector3::new(0.05, -0.02, 0.9);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let clean = observe(can, &r, &t, &Camera::REAL275, &SensorNoise::none(), 100_000, &mut rng);
    let noisy = observe(can, &r, &t, &Camera::REAL275, &SensorNoise::default(), 100_000, &mut rng);
    // The visible side faces the camera: on average nearer than the centre.
    let view = t.normalize();
    let depth_offset: f64 =
        clean.points.iter().map(|p| (p.coords.cast::<f64>() - t).dot(&view)).sum::<f64>() / clean.points.len() as f64;
    assert!(depth_offset < -0.01, "mean depth offset {depth_offset}");
    let spread = |pts: &[Point3<f32>]| {
        let d: Vec<f64> = pts.iter().map(|x| nearest_model_point(can, &r, &t, x).0).collect();
        d.iter().sum::<f64>() / d.len() as f64
    };
    assert!(spread(&noisy.points) > spread(&clean.points));
    assert!(noisy.points.len() < clean.points.len(), "dropout removes pixels");
    assert_eq!(clean.visible_pixels, noisy.visible_pixels);
}

#[test]
fn the_initial_pose_noise_matches_its_documented_shape() {
    let noise = InitNoise::default();
    let gt = georef::geometry::PoseEstimate {
        rotation: Matrix3::identity(),
        translation: Vector3::new(0.0, 0.0, 0.8),
        size: Vector3::new(0.1, 0.2, 0.1),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let n = 4000;
    let (mut rot, mut trans, mut size_ok) = (Vec::new(), Vec::new(), 0);
    for _ in 0..n {
        let e = noise.sample(&gt, None, &mut rng);
        let cos = ((e.rotation.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        rot.push(cos.acos().to_degrees());
        trans.push((e.translation - gt.translation).norm());
        if (0..3).all(|a| (e.size[a] / gt.size[a] - 1.0).abs() <= 0.2) {
            size_ok += 1;
        }
    }
    rot.sort_by(f64::total_cmp);
    trans.sort_by(f64::total_cmp);
    let frac = |v: &[f64], lo: f64, hi: f64| v.iter().filter(|&&x| lo <= x && x <= hi).count() as f64 / v.len() as f64;
    assert!((8.5..11.5).contains(&rot[n / 2]), "median rotation error {}", rot[n / 2]);
    assert!(frac(&rot, 5.0, 30.0) > 0.75, "5–30°: {}", frac(&rot, 5.0, 30.0));
    assert!(frac(&rot, 60.0, 150.0) > 0.02 && frac(&rot, 60.0, 150.0) < 0.08, "outliers");
    assert!(frac(&trans, 0.01, 0.05) > 0.8, "1–5 cm: {}", frac(&trans, 0.01, 0.05));
    assert!(size_ok as f64 / n as f64 > 0.8, "sizes within 20 %: {size_ok}");
    // No noise: the truth.
    assert_eq!(InitNoise::none().sample(&gt, None, &mut rng), gt);
}

#[test]
fn bad_configurations_are_refused_with_the_parameter_named() {
    let lib = library();
    let cases: Vec<(SceneConfig, &str)> = vec![
        (SceneConfig { objects_min: 0, ..SceneConfig::default() }, "objects per frame"),
        (SceneConfig { objects_min: 7, objects_max: 6, ..SceneConfig::default() }, "objects per frame"),
        (SceneConfig { distance_min_m: 1.3, ..SceneConfig::default() }, "distance range"),
        (SceneConfig { distance_max_m: f64::NAN, ..SceneConfig::default() }, "distance range"),
        (SceneConfig { elevation_max_deg: 95.0, ..SceneConfig::default() }, "elevation"),
        (SceneConfig { max_points: 0, ..SceneConfig::default() }, "cloud points"),
        (
            SceneConfig { sensor: SensorNoise { dropout: 1.5, ..SensorNoise::default() }, ..SceneConfig::default() },
            "sensor dropout",
        ),
        (
            SceneConfig { init: InitNoise { rot_median_deg: -1.0, ..InitNoise::default() }, ..SceneConfig::default() },
            "rot_median_deg",
        ),
        (
            SceneConfig { init: InitNoise { outlier_prob: 2.0, ..InitNoise::default() }, ..SceneConfig::default() },
            "outlier_prob",
        ),
    ];
    for (cfg, word) in cases {
        let err = SceneGenerator::new(lib, cfg).unwrap_err();
        assert!(matches!(err, SceneError::Config(_)));
        assert!(err.to_string().contains(word), "{err} should name {word}");
    }
}

#[test]
fn a_missing_or_broken_model_directory_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = ModelLibrary::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("instances.json"), "{err}");
    std::fs::write(dir.path().join("instances.json"), "{\"x\": {\"category\": \"teapot\"}}").unwrap();
    let err = ModelLibrary::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("instances.json"), "{err}");
    std::fs::write(
        dir.path().join("instances.json"),
        r#"{"x": {"category": "mug", "diagonal_m": 0.2, "file": "x.ply", "size_m": [0.1, 0.1, 0.1], "split": "test"}}"#,
    )
    .unwrap();
    let err = ModelLibrary::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("model of x"), "{err}");
}

#[test]
fn a_turned_lid_keeps_the_base_moves_the_lid_rigidly_and_resizes_the_box() {
    let lib = library();
    for m in lib.models().iter().filter(|m| m.category == Category::Laptop) {
        let same = m.with_lid_turned(0.0).unwrap();
        assert!((same.size - m.size).norm() < 1e-6, "{}: an unturned lid keeps the size", m.name);
        for deg in [-20.0, 15.0, 30.0] {
            let t = m.with_lid_turned(deg).unwrap();
            assert_eq!(t.surfels.points.len(), m.surfels.points.len());
            // The new model is centred on its own box, and that box is its size.
            for a in 0..3 {
                let lo = t.surfels.points.iter().map(|p| p[a]).fold(f32::INFINITY, f32::min) as f64;
                let hi = t.surfels.points.iter().map(|p| p[a]).fold(f32::NEG_INFINITY, f32::max) as f64;
                assert!((lo + hi).abs() < 1e-4, "{} {deg}°: axis {a} not centred", t.name);
                assert!((t.size[a] / (hi - lo) - m.size[a] / (2.0 * m.surfels.points.iter().map(|p| p[a].abs()).fold(0.0f32, f32::max) as f64)).abs() < 0.03);
            }
            // Every point moved by one of two rigid motions: the base's (a shift) and the
            // lid's (that shift and the turn about z); z never changes shape.
            let moved: Vec<Vector3<f32>> = t.surfels.points.iter().zip(&m.surfels.points).map(|(a, b)| a - b).collect();
            let same_as = |s: &Vector3<f32>| moved.iter().filter(|d| (*d - s).norm() < 1e-5).count();
            let shift = *moved.iter().max_by_key(|s| same_as(s)).unwrap();
            let base = same_as(&shift);
            assert!(base * 10 > m.surfels.points.len(), "{} {deg}°: the base moved with the lid", t.name);
            assert!(base * 10 < m.surfels.points.len() * 9, "{} {deg}°: nothing turned", t.name);
            assert!(moved.iter().all(|d| (d.z - shift.z).abs() < 1e-5));
            // Opening the lid further lowers its top: the box gets flatter.
            if deg > 0.0 {
                assert!(t.size.y < m.size.y, "{} {deg}°: {} vs {}", t.name, t.size.y, m.size.y);
            }
        }
        assert!(m.with_lid_turned(41.0).is_err() && m.with_lid_turned(f64::NAN).is_err());
    }
    let mug = lib.models().iter().find(|m| m.category == Category::Mug).unwrap();
    assert!(mug.with_lid_turned(10.0).unwrap_err().to_string().contains("only a laptop"));
}

#[test]
fn lid_variants_make_new_laptops_without_changing_the_category_shares() {
    let lib = library();
    let plain = SceneConfig { split: Split::Train, seed: 5, ..SceneConfig::default() };
    let lids = SceneConfig { laptop_lid_deg: vec![-15.0, 15.0, 30.0], ..plain.clone() };
    let (a, b) = (SceneGenerator::new(lib, plain).unwrap(), SceneGenerator::new(lib, lids).unwrap());
    assert_eq!(b.models().len(), a.models().len() + 3 * 3);
    let originals: Vec<Vector3<f64>> = a.models().iter().filter(|m| m.category == Category::Laptop).map(|m| m.size).collect();
    let (mut laptops, mut turned, mut counts) = (0, 0, [[0usize; 6]; 2]);
    for i in 0..150 {
        for (g, c) in [&a, &b].into_iter().zip(&mut counts) {
            for o in g.frame(i).objects {
                c[o.category.index()] += 1;
            }
        }
        for o in b.frame(i).objects.into_iter().filter(|o| o.category == Category::Laptop) {
            laptops += 1;
            turned += usize::from(originals.iter().all(|s| (s - o.gt.size).norm() > 1e-9));
        }
    }
    // Three of four laptops drawn are turned ones.
    assert!(turned * 10 > laptops * 6 && turned * 10 < laptops * 9, "{turned} of {laptops}");
    for c in 0..6 {
        let (x, y) = (counts[0][c] as f64, counts[1][c] as f64);
        assert!((x - y).abs() < 0.25 * x.max(y), "category {c}: {x} vs {y} objects");
    }
    let bad = SceneConfig { laptop_lid_deg: vec![45.0], ..SceneConfig::default() };
    assert!(matches!(SceneGenerator::new(lib, bad), Err(SceneError::Config(m)) if m.contains("lid turn")));
}

#[test]
fn a_stretched_instance_is_its_shape_at_another_size_and_a_round_one_stays_round() {
    let lib = library();
    let stretch = Vector3::new(1.3, 0.8, 1.1);
    for m in lib.models() {
        let s = m.with_scale(stretch).unwrap();
        let round = !matches!(m.category, Category::Camera | Category::Laptop);
        let applied = if round { Vector3::new(1.3, 0.8, 1.3) } else { stretch };
        assert!((s.size - m.size.component_mul(&applied)).norm() < 1e-9, "{}: {:?}", m.name, s.size);
        // Every point moves with its axis' factor, so the unit-box shape is the instance's.
        for (a, b) in s.surfels.points.iter().zip(&m.surfels.points) {
            assert!((a - b.component_mul(&applied.cast())).norm() < 1e-6);
        }
        assert_eq!(s.handle, m.handle, "{}: the handle's points stay the handle", m.name);
        assert_ne!(s.name, m.name);
        // Its box is still the extent of its points (the ground truth stays tight).
        for a in 0..3 {
            let ext = 2.0 * s.surfels.points.iter().map(|p| p[a].abs()).fold(0.0f32, f32::max) as f64;
            assert!((ext / s.size[a] - 1.0).abs() < 0.02, "{} axis {a}", s.name);
        }
    }
    let m = &lib.models()[0];
    for bad in [Vector3::new(0.4, 1.0, 1.0), Vector3::new(1.0, 2.5, 1.0), Vector3::new(1.0, 1.0, f64::NAN)] {
        assert!(m.with_scale(bad).unwrap_err().to_string().contains("instance scale"), "{bad:?}");
    }
}

#[test]
fn size_variants_draw_stretched_instances_without_changing_the_category_shares() {
    let lib = library();
    let plain = SceneConfig { split: Split::Train, seed: 9, ..SceneConfig::default() };
    let scales = vec![[1.25, 1.0, 0.9], [0.8, 1.2, 1.0], [1.1, 0.75, 1.3]];
    let sized = SceneConfig { instance_scales: scales, ..plain.clone() };
    let (a, b) = (SceneGenerator::new(lib, plain).unwrap(), SceneGenerator::new(lib, sized).unwrap());
    assert_eq!(b.models().len(), 4 * a.models().len());
    let originals: Vec<Vector3<f64>> = a.models().iter().map(|m| m.size).collect();
    let (mut objects, mut stretched, mut counts) = (0, 0, [[0usize; 6]; 2]);
    for i in 0..150 {
        for (g, c) in [&a, &b].into_iter().zip(&mut counts) {
            for o in g.frame(i).objects {
                c[o.category.index()] += 1;
            }
        }
        for o in b.frame(i).objects {
            objects += 1;
            stretched += usize::from(originals.iter().all(|s| (s - o.gt.size).norm() > 1e-9));
        }
    }
    // Three of four objects drawn are stretched.
    assert!(stretched * 10 > objects * 6 && stretched * 10 < objects * 9, "{stretched} of {objects}");
    for c in 0..6 {
        let (x, y) = (counts[0][c] as f64, counts[1][c] as f64);
        assert!((x - y).abs() < 0.25 * x.max(y), "category {c}: {x} vs {y} objects");
    }
    let bad = SceneConfig { instance_scales: vec![[1.0, 3.0, 1.0]], ..SceneConfig::default() };
    assert!(matches!(SceneGenerator::new(lib, bad), Err(SceneError::Config(m)) if m.contains("instance scale")));
}

#[test]
fn a_size_pull_moves_initial_sizes_towards_the_mean_and_draws_nothing_without_one() {
    let gt = georef::geometry::PoseEstimate {
        rotation: Matrix3::identity(),
        translation: Vector3::new(0.0, 0.0, 0.8),
        size: Vector3::new(0.1, 0.2, 0.1),
    };
    let mean = Vector3::new(0.3, 0.1, 0.3);
    let plain = InitNoise::default();
    let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(3), ChaCha8Rng::seed_from_u64(3));
    for _ in 0..50 {
        let (x, y) = (plain.sample(&gt, None, &mut a), plain.sample(&gt, Some(&mean), &mut b));
        assert_eq!((x.rotation, x.translation, x.size), (y.rotation, y.translation, y.size));
    }
    let pulled = InitNoise { size_pull: 1.0, size_sigma: 0.0, size_axis_sigma: 0.0, outlier_prob: 0.0, ..plain };
    pulled.validate().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut mean_pull = 0.0;
    for _ in 0..2000 {
        let e = pulled.sample(&gt, Some(&mean), &mut rng);
        // Exactly on the segment from the true size to the mean.
        let u = (e.size.x - gt.size.x) / (mean.x - gt.size.x);
        assert!((0.0..=1.0).contains(&u) && (e.size - (gt.size + (mean - gt.size) * u)).norm() < 1e-12);
        mean_pull += u / 2000.0;
    }
    assert!((mean_pull - 0.5).abs() < 0.03, "mean pull {mean_pull}");
    assert!(InitNoise { size_pull: 1.5, ..plain }.validate().is_err());
}
