//! The refiner's arithmetic without the network: rot6d, the translation update, the
//! initial-rotation repair and the release's ball sampling.

use georef::refine::sampling::{ball_sample, GROWTH, MIN_RADIUS_M};
use georef::refine::update::{rot6d_to_matrix, sanitize_rotation, update_translation};
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;

fn assert_close(a: &Matrix3<f64>, b: &Matrix3<f64>, tol: f64) {
    assert!((a - b).amax() <= tol, "{a}\nvs\n{b}");
}

#[test]
fn rot6d_gram_schmidt_by_hand() {
    // a = (1, 1, 0), b = (0, 0, 1): x̂ = (1, 1, 0)/√2, ẑ = x̂ × b / |…| = (1, -1, 0)/√2,
    // ŷ = ẑ × x̂ = (0, 0, 1).
    let r = rot6d_to_matrix(&[1.0, 1.0, 0.0, 0.0, 0.0, 1.0]).unwrap();
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let want = Matrix3::new(h, 0.0, h, h, 0.0, -h, 0.0, 1.0, 0.0);
    assert_close(&r, &want, 1e-15);
    // Scale of a and the component of b along a do not matter.
    let r2 = rot6d_to_matrix(&[3.0, 3.0, 0.0, 5.0, 5.0, 2.0]).unwrap();
    assert_close(&r2, &want, 1e-15);
    assert_close(&rot6d_to_matrix(&[2.0, 0.0, 0.0, 0.5, 4.0, 0.0]).unwrap(), &Matrix3::identity(), 1e-15);
}

#[test]
fn rot6d_of_arbitrary_vectors_is_a_rotation_with_x_along_a() {
    let r = rot6d_to_matrix(&[0.3, -1.2, 0.7, 2.0, 0.1, -0.4]).unwrap();
    assert_close(&(r.transpose() * r), &Matrix3::identity(), 1e-14);
    assert!((r.determinant() - 1.0).abs() < 1e-14);
    let a = Vector3::new(0.3, -1.2, 0.7).normalize();
    assert!((r.column(0) - a).amax() < 1e-15);
    // b lies in the plane of the first two columns.
    assert!(r.column(2).dot(&Vector3::new(2.0, 0.1, -0.4)).abs() < 1e-14);
}

#[test]
fn rot6d_degenerate_outputs_are_errors() {
    assert!(rot6d_to_matrix(&[0.0; 6]).is_err());
    assert!(rot6d_to_matrix(&[1.0, 2.0, 3.0, 2.0, 4.0, 6.0]).is_err(), "b parallel to a");
    assert!(rot6d_to_matrix(&[f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0]).is_err());
}

#[test]
fn translation_update_in_image_space() {
    let t0 = Vector3::new(0.1, -0.05, 0.8);
    let (fx, fy) = (600.0, 500.0);
    // The identity step leaves the translation alone.
    let same = update_translation(&t0, &[0.0, 0.0, 1.0], fx, fy).unwrap();
    assert!((same - t0).amax() < 1e-15);
    // vz scales the depth; (vx, vy) are a shift of the projected centre in pixels.
    let t1 = update_translation(&t0, &[5.0, -3.0, 1.1], fx, fy).unwrap();
    let z1 = 0.88;
    let want = Vector3::new(z1 * (5.0 / 600.0 + 0.125), z1 * (-3.0 / 500.0 - 0.0625), z1);
    assert!((t1 - want).amax() < 1e-15, "{t1} vs {want}");
    // The projected centre moves by exactly (vx, vy) pixels (here relative to the optical axis).
    let u0 = fx * t0.x / t0.z;
    let u1 = fx * t1.x / t1.z;
    assert!((u1 - u0 - 5.0).abs() < 1e-12);
    assert!(update_translation(&t0, &[0.0, 0.0, -0.5], fx, fy).is_err(), "behind the camera");
    assert!(update_translation(&t0, &[f64::INFINITY, 0.0, 1.0], fx, fy).is_err());
}

#[test]
fn nearly_orthonormal_rotations_are_repaired_and_others_refused() {
    let r = Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
    let mut noisy = r;
    noisy[(0, 1)] += 0.01;
    noisy[(2, 2)] -= 0.008;
    let fixed = sanitize_rotation(&noisy).unwrap();
    assert_close(&(fixed.transpose() * fixed), &Matrix3::identity(), 1e-14);
    assert!((fixed.determinant() - 1.0).abs() < 1e-14);
    assert!((fixed - r).amax() < 0.02);
    // An exact rotation passes unchanged (up to rounding).
    assert_close(&sanitize_rotation(&r).unwrap(), &r, 1e-14);

    let reasons = [
        sanitize_rotation(&(r * 2.0)).unwrap_err(),
        sanitize_rotation(&(-r)).unwrap_err(),
        sanitize_rotation(&Matrix3::zeros()).unwrap_err(),
        sanitize_rotation(&Matrix3::from_element(f64::NAN)).unwrap_err(),
    ];
    assert!(reasons[0].contains("not orthonormal"), "{}", reasons[0]);
    assert!(reasons[1].contains("determinant"), "{}", reasons[1]);
    assert!(reasons[2].contains("determinant"), "{}", reasons[2]);
    assert!(reasons[3].contains("non-finite"), "{}", reasons[3]);
}

fn shell(n: usize, radius: f32, center: Vector3<f32>) -> Vec<Point3<f32>> {
    (0..n)
        .map(|i| {
            let a = i as f32 * 2.399_963; // golden-angle spiral on the sphere
            let z = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - z * z).sqrt();
            Point3::from(center + radius * Vector3::new(r * a.cos(), r * a.sin(), z))
        })
        .collect()
}

#[test]
fn ball_grows_when_fewer_than_ten_points_are_inside() {
    let c = Vector3::new(0.0f32, 0.0, 0.7);
    let mut pts = shell(5, 0.01, c); // 5 points inside the 5 cm minimum ball
    pts.extend(shell(20, 0.08, c)); // reached after 5 growths (0.05 · 1.1^5 = 0.0805)
    pts.extend(shell(300, 0.5, c)); // never reached
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let s = ball_sample(&pts, &c.cast(), &Vector3::new(0.01, 0.01, 0.01), 512, &mut rng).unwrap();
    assert!((s.radius - MIN_RADIUS_M * GROWTH.powi(5)).abs() < 1e-12, "radius {}", s.radius);
    assert_eq!(s.inside, 25);
    assert_eq!(s.points.len(), 512);
    assert!(s.points.iter().all(|p| (p - c).norm() < 0.081));
}

#[test]
fn ball_radius_follows_the_initial_size() {
    let c = Vector3::new(0.05f32, 0.0, 0.6);
    let size = Vector3::new(0.1, 0.2, 0.2); // |s0| = 0.3, r = 0.18
    let mut pts = shell(50, 0.17, c);
    pts.extend(shell(50, 0.19, c));
    let s = ball_sample(&pts, &c.cast(), &size, 512, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
    assert!((s.radius - 0.18).abs() < 1e-12);
    assert_eq!(s.inside, 50);
}

#[test]
fn no_point_inside_after_ten_growths_uses_the_whole_cloud() {
    let c = Vector3::new(0.0f32, 0.0, 1.0);
    let pts = shell(40, 1.0, c);
    let s = ball_sample(&pts, &c.cast(), &Vector3::new(0.01, 0.01, 0.01), 512, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
    assert_eq!(s.inside, 0);
    assert!((s.radius - MIN_RADIUS_M * GROWTH.powi(10)).abs() < 1e-12);
    let distinct: std::collections::HashSet<_> = s.points.iter().map(|p| p.map(f32::to_bits)).collect();
    assert_eq!(distinct.len(), 40, "every point of the cloud is used");
}

#[test]
fn fewer_than_n_points_are_repeated_evenly() {
    let c = Vector3::new(0.0f32, 0.0, 0.5);
    let pts = shell(7, 0.02, c);
    let s = ball_sample(&pts, &c.cast(), &Vector3::new(0.1, 0.1, 0.1), 512, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    assert_eq!(s.points.len(), 512);
    let mut counts: HashMap<_, usize> = HashMap::new();
    for p in &s.points {
        *counts.entry(p.map(f32::to_bits)).or_default() += 1;
    }
    assert_eq!(counts.len(), 7);
    // The set is tiled ceil(512 / 7) = 74 times and 512 of the 518 copies drawn.
    assert!(counts.values().all(|&k| (68..=74).contains(&k)), "{counts:?}");
}

#[test]
fn more_than_n_points_are_drawn_without_repetition_and_seeded() {
    let c = Vector3::new(0.0f32, 0.1, 0.9);
    let pts = shell(3000, 0.05, c);
    let size = Vector3::new(0.2, 0.2, 0.2);
    let draw = |seed| ball_sample(&pts, &c.cast(), &size, 512, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap().points;
    let a = draw(11);
    let distinct: std::collections::HashSet<_> = a.iter().map(|p| p.map(f32::to_bits)).collect();
    assert_eq!(distinct.len(), 512);
    assert_eq!(a, draw(11), "same seed, same sample");
    assert_ne!(a, draw(12), "another seed, another sample");
}

#[test]
fn empty_cloud_gives_no_sample() {
    assert!(ball_sample(&[], &Vector3::new(0.0, 0.0, 1.0), &Vector3::new(0.1, 0.1, 0.1), 512, &mut ChaCha8Rng::seed_from_u64(0)).is_none());
}
