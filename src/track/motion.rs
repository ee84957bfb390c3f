//! The object's motion between two frames, from its own clouds.
//!
//! Objects are static and the camera moves, so between two camera frames a tracked
//! object's pose in the camera frame changes by the camera's motion. The network reads
//! that change poorly where it reads the pose poorly (a laptop's translation follows the
//! observed centroid, a camera's rotation barely moves: docs/training.md, "Session 15"),
//! and a track seeded with the previous pose then lags. Two consecutive clouds of one
//! object, though, are nearly the same surface seen a centimetre and a degree apart, so a
//! rigid alignment of the one onto the other measures the motion without any shape
//! model: the track's centre is carried by it before the network's step. (Its rotation
//! is not: a mug's or a bottle's body aligns onto itself whatever it turned about its
//! axis.)

use nalgebra::{Matrix3, Point3, Vector3};

/// Points of the current cloud aligned (a strided subset, whatever the cloud's size).
pub const SOURCE_POINTS: usize = 128;
/// Points kept of a track's last cloud (a strided subset).
pub const KEPT_POINTS: usize = 512;
/// Alignment iterations at most.
const ITERATIONS: usize = 20;
/// The share of closest pairs each iteration fits (the rest: mask leaks, newly seen or
/// newly hidden surface).
const INLIER_SHARE: f64 = 0.8;
/// A motion larger than this between two frames (30 Hz: 3 m/s, 600°/s) is not a camera's
/// and the alignment is not trusted.
const MAX_TRANSLATION_M: f64 = 0.1;
/// See [`MAX_TRANSLATION_M`].
const MAX_ROTATION_DEG: f64 = 20.0;

/// A rigid motion `x ↦ rotation · x + translation` (camera frame, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// The rotation.
    pub rotation: Matrix3<f64>,
    /// The translation.
    pub translation: Vector3<f64>,
}

/// At most `n` points of `points`, evenly strided (the whole cloud when it is smaller).
pub fn strided(points: &[Point3<f32>], n: usize) -> Vec<Point3<f32>> {
    if points.len() <= n {
        return points.to_vec();
    }
    (0..n).map(|i| points[i * points.len() / n]).collect()
}

fn to_f64(points: &[Point3<f32>]) -> Vec<Vector3<f64>> {
    points.iter().filter(|p| p.iter().all(|c| c.is_finite())).map(|p| p.coords.cast::<f64>()).collect()
}

fn centroid(points: &[Vector3<f64>]) -> Vector3<f64> {
    points.iter().sum::<Vector3<f64>>() / points.len() as f64
}

/// The motion that carries `previous` (the object's cloud in the frame its pose was last
/// refined in) onto `current`: trimmed point-to-point ICP from the centroids' offset.
/// `None` when either cloud has fewer than 8 finite points or the result is not a
/// plausible camera motion (then the caller keeps the previous pose as it is).
pub fn cloud_motion(previous: &[Point3<f32>], current: &[Point3<f32>]) -> Option<Motion> {
    let target = to_f64(previous);
    let source = to_f64(&strided(current, SOURCE_POINTS));
    if target.len() < 8 || source.len() < 8 {
        return None;
    }
    // Estimate the inverse motion (current → previous): the source moves, the target's
    // nearest points stay fixed.
    let mut rotation = Matrix3::identity();
    let mut translation = centroid(&target) - centroid(&source);
    let keep = ((source.len() as f64 * INLIER_SHARE).ceil() as usize).max(3);
    let mut pairs: Vec<(f64, usize, usize)> = Vec::with_capacity(source.len());
    for _ in 0..ITERATIONS {
        pairs.clear();
        for (i, s) in source.iter().enumerate() {
            let moved = rotation * s + translation;
            let (j, d) = target
                .iter()
                .enumerate()
                .map(|(j, t)| (j, (t - moved).norm_squared()))
                .min_by(|a, b| a.1.total_cmp(&b.1))?;
            pairs.push((d, i, j));
        }
        pairs.select_nth_unstable_by(keep - 1, |a, b| a.0.total_cmp(&b.0));
        let kept = &pairs[..keep];
        let src_mean = kept.iter().map(|&(_, i, _)| source[i]).sum::<Vector3<f64>>() / keep as f64;
        let tgt_mean = kept.iter().map(|&(_, _, j)| target[j]).sum::<Vector3<f64>>() / keep as f64;
        let h: Matrix3<f64> =
            kept.iter().map(|&(_, i, j)| (source[i] - src_mean) * (target[j] - tgt_mean).transpose()).sum();
        let svd = h.svd(true, true);
        let (u, v_t) = (svd.u?, svd.v_t?);
        // A flat or linear overlap leaves the rotation undetermined: keep the translation.
        let sv = svd.singular_values;
        let next_rotation = if sv[1] > 1e-9 * sv[0].max(1e-30) {
            let v = v_t.transpose();
            let d = (v * u.transpose()).determinant().signum();
            v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose()
        } else {
            rotation
        };
        let next_translation = tgt_mean - next_rotation * src_mean;
        let change = (next_rotation - rotation).norm() + (next_translation - translation).norm();
        rotation = next_rotation;
        translation = next_translation;
        if change < 1e-7 {
            break;
        }
    }
    // Invert: previous → current.
    let forward = Motion { rotation: rotation.transpose(), translation: -(rotation.transpose() * translation) };
    // Clamped: an exact identity's trace may round above 3.
    let angle = ((forward.rotation.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    let plausible = forward.translation.iter().all(|c| c.is_finite())
        && forward.translation.norm() <= MAX_TRANSLATION_M
        && angle.is_finite()
        && angle <= MAX_ROTATION_DEG;
    plausible.then_some(forward)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A box's three visible faces, as a depth camera sees them.
    fn box_surface(n: usize, rng: &mut ChaCha8Rng) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|i| {
                let (a, b) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                let p = match i % 3 {
                    0 => Vector3::new(a * 0.06, b * 0.04, -0.05),
                    1 => Vector3::new(-0.06, a * 0.04, b * 0.05),
                    _ => Vector3::new(a * 0.06, -0.04, b * 0.05),
                };
                p + Vector3::new(0.05, -0.02, 0.7)
            })
            .collect()
    }

    fn points(v: &[Vector3<f64>]) -> Vec<Point3<f32>> {
        v.iter().map(|p| Point3::from(p.cast::<f32>())).collect()
    }

    #[test]
    fn the_motion_between_two_noisy_views_is_recovered() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let before = box_surface(900, &mut rng);
        let turn = Rotation3::from_euler_angles(0.01, -0.02, 0.015).into_inner();
        let shift = Vector3::new(0.008, -0.004, 0.006);
        // Another sampling of the same surface, moved, with 1 mm noise and a few leaks.
        let mut after: Vec<Vector3<f64>> = box_surface(700, &mut rng)
            .iter()
            .map(|p| turn * p + shift + Vector3::from_fn(|_, _| rng.random_range(-0.001..0.001)))
            .collect();
        after.extend((0..20).map(|_| Vector3::new(rng.random_range(-0.2..0.2), 0.1, rng.random_range(0.6..0.9))));
        let m = cloud_motion(&points(&before), &points(&after)).unwrap();
        // The translation is judged where it matters: at the object.
        let centre = Vector3::new(0.05, -0.02, 0.7);
        let err = (m.rotation * centre + m.translation - (turn * centre + shift)).norm();
        assert!(err < 0.0015, "centre moved wrongly by {err} m");
    }

    #[test]
    fn identical_degenerate_or_implausible_clouds_give_no_motion_or_none() {
        let same = vec![Point3::new(0.0f32, 0.0, 0.7); 16];
        let m = cloud_motion(&same, &same).unwrap();
        assert!((m.rotation - Matrix3::identity()).norm() < 1e-12 && m.translation.norm() < 1e-12);
        assert_eq!(cloud_motion(&same[..4], &same), None, "too few points");
        let far: Vec<Point3<f32>> = same.iter().map(|p| p + nalgebra::Vector3::new(0.5, 0.0, 0.0)).collect();
        assert_eq!(cloud_motion(&same, &far), None, "half a metre in one frame is no camera motion");
        let nan = vec![Point3::new(f32::NAN, 0.0, 0.7); 16];
        assert_eq!(cloud_motion(&nan, &same), None);
    }
}
