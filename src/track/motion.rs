//! Objects' motion between two frames, from their clouds.
//!
//! Objects are static and the camera moves, so between two camera frames a tracked
//! object's pose in the camera frame changes by the camera's motion. The network reads
//! that change poorly where it reads the pose poorly (a laptop's translation follows the
//! observed centroid, a camera's rotation barely moves: docs/training.md, "Session 15"),
//! and a track seeded with the previous pose then lags. Two consecutive clouds of one
//! object, though, are nearly the same surface seen a centimetre and a degree apart, so a
//! rigid alignment of the one onto the other measures the motion without any shape
//! model: the track's pose is carried by it before the network's step. One object's
//! alignment measures its centre's motion but not always its rotation (a mug's or a
//! bottle's body aligns onto itself whatever it turned about its axis); the objects that
//! moved with the camera, aligned together, measure the rotation too ([`scene_motions`]).

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Point3, Vector3};

/// Points of the current cloud aligned (a strided subset, whatever the cloud's size).
pub const SOURCE_POINTS: usize = 256;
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

/// One object's two clouds, ready to align: `target` (the previous cloud) stays, `source`
/// (a strided subset of the current one) moves.
struct Views {
    target: Vec<Vector3<f64>>,
    /// `target` for nearest-neighbour queries.
    tree: ImmutableKdTree<f64, 3>,
    source: Vec<Vector3<f64>>,
}

impl Views {
    /// `None` when either cloud has fewer than 8 finite points.
    fn new(previous: &[Point3<f32>], current: &[Point3<f32>]) -> Option<Views> {
        let (target, source) = (to_f64(previous), to_f64(&strided(current, SOURCE_POINTS)));
        if target.len() < 8 || source.len() < 8 {
            return None;
        }
        let coords: Vec<[f64; 3]> = target.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = ImmutableKdTree::new_from_slice(&coords).ok()?;
        Some(Views { target, tree, source })
    }

    /// The closest [`INLIER_SHARE`] of (squared distance, source point, its nearest target
    /// point) with the source moved by `(rotation, translation)`.
    fn closest_pairs(&self, rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> Vec<(f64, Vector3<f64>, Vector3<f64>)> {
        let mut pairs: Vec<(f64, Vector3<f64>, Vector3<f64>)> = self
            .source
            .iter()
            .filter_map(|s| {
                let moved = rotation * s + translation;
                let nearest = self.tree.query(&[moved.x, moved.y, moved.z]).nearest_one::<SquaredEuclidean<f64>>().execute();
                let t = self.target.get(usize::try_from(nearest.item).ok()?)?;
                Some((nearest.distance, *s, *t))
            })
            .collect();
        let keep = ((pairs.len() as f64 * INLIER_SHARE).ceil() as usize).clamp(3, pairs.len());
        pairs.select_nth_unstable_by(keep - 1, |a, b| a.0.total_cmp(&b.0));
        pairs.truncate(keep);
        pairs
    }

    /// The root mean square distance of the closest pairs under a motion of the source.
    fn residual(&self, rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> f64 {
        let pairs = self.closest_pairs(rotation, translation);
        (pairs.iter().map(|p| p.0).sum::<f64>() / pairs.len() as f64).sqrt()
    }
}

/// Trimmed point-to-point ICP of every object's source onto its own target with one
/// shared motion (current → previous), from `(rotation, translation)`. Each object's
/// pairs are trimmed on their own, so one object's leak does not crowd out another's
/// surface.
fn align(
    objects: &[&Views],
    mut rotation: Matrix3<f64>,
    mut translation: Vector3<f64>,
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    for _ in 0..ITERATIONS {
        let pairs: Vec<_> = objects.iter().flat_map(|o| o.closest_pairs(&rotation, &translation)).collect();
        let n = pairs.len() as f64;
        let src_mean = pairs.iter().map(|p| p.1).sum::<Vector3<f64>>() / n;
        let tgt_mean = pairs.iter().map(|p| p.2).sum::<Vector3<f64>>() / n;
        let h: Matrix3<f64> = pairs.iter().map(|(_, s, t)| (s - src_mean) * (t - tgt_mean).transpose()).sum();
        let svd = h.svd(true, true);
        let (u, v_t) = (svd.u?, svd.v_t?);
        // A flat or linear overlap leaves the rotation undetermined: keep the translation.
        let sv = svd.singular_values;
        let next_rotation = if sv[1] > 1e-9 * sv[0].max(1e-30) { proper_rotation(&u, &v_t) } else { rotation };
        let next_translation = tgt_mean - next_rotation * src_mean;
        let change = (next_rotation - rotation).norm() + (next_translation - translation).norm();
        rotation = next_rotation;
        translation = next_translation;
        if change < 1e-7 {
            break;
        }
    }
    Some((rotation, translation))
}

/// The rotation `V·diag(1, 1, ±1)·Uᵀ` of an SVD `U·Σ·Vᵀ` (Kabsch: no reflection).
fn proper_rotation(u: &Matrix3<f64>, v_t: &Matrix3<f64>) -> Matrix3<f64> {
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose()
}

/// The rotation nearest (in Frobenius norm) to the mean of `rotations`: a start for the
/// shared motion that agrees with every object's own.
fn mean_rotation(rotations: impl Iterator<Item = Matrix3<f64>>) -> Option<Matrix3<f64>> {
    let sum: Matrix3<f64> = rotations.sum();
    let svd = sum.transpose().svd(true, true);
    Some(proper_rotation(&svd.u?, &svd.v_t?))
}

/// The previous → current motion of an alignment's current → previous one, if it is a
/// plausible camera motion between two frames.
fn forward(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Option<Motion> {
    let m = Motion { rotation: rotation.transpose(), translation: -(rotation.transpose() * translation) };
    // Clamped: an exact identity's trace may round above 3.
    let angle = ((m.rotation.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    let plausible = m.translation.iter().all(|c| c.is_finite())
        && m.translation.norm() <= MAX_TRANSLATION_M
        && angle.is_finite()
        && angle <= MAX_ROTATION_DEG;
    plausible.then_some(m)
}

/// How far one object's pose can be carried to the current frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Carry {
    /// The object moved with the rest of the scene (the camera's motion): the shared
    /// motion, measured on every such object at once, carries its rotation; its own
    /// motion, measured where its points are, its centre.
    Scene {
        /// The shared motion.
        scene: Motion,
        /// The object's own.
        own: Motion,
    },
    /// Its own motion, whose rotation only its own surface measures (a mug's or a
    /// bottle's body aligns onto itself whatever it turned about its axis): carry the
    /// centre only.
    Own(Motion),
}

/// A share above its own alignment's residual, plus this, that the scene's motion may
/// leave on an object that moved with it: two alignments of one static object differ by
/// sensor noise and newly seen surface, a millimetre or two, where an object moved by a
/// hand leaves a centimetre.
const SCENE_RESIDUAL_SLACK_M: f64 = 0.001;
/// See [`SCENE_RESIDUAL_SLACK_M`].
const SCENE_RESIDUAL_RATIO: f64 = 1.5;

/// One object's cloud in the frame its pose was last refined in, and in the current one.
pub type CloudPair<'a> = (&'a [Point3<f32>], &'a [Point3<f32>]);

/// One object's own alignment: its previous → current motion, the current → previous
/// alignment it came from, and that alignment's residual (m).
struct OwnMotion {
    forward: Motion,
    inverse: (Matrix3<f64>, Vector3<f64>),
    residual: f64,
}

/// Each object's motion between two frames, from its (previous, current) clouds.
///
/// Objects that the camera's motion alone moved share one rigid motion, and together
/// they measure its rotation far better than any one of them: their surfaces lie apart,
/// so a turn moves them by a lever arm, where a lone mug or can body looks the same
/// turned about its axis. So the motion is first aligned on all objects at once; an
/// object whose own alignment explains its clouds clearly better than the shared one
/// (it was moved by something else) is left out, the rest are aligned again, and every
/// object the shared motion explains gets [`Carry::Scene`] when at least two do. The
/// others get [`Carry::Own`], or `None` where their own alignment fails.
pub fn scene_motions(pairs: &[CloudPair]) -> Vec<Option<Carry>> {
    let views: Vec<Option<Views>> = pairs.iter().map(|(p, c)| Views::new(p, c)).collect();
    let own: Vec<Option<OwnMotion>> = views
        .iter()
        .map(|v| {
            let v = v.as_ref()?;
            let (r, t) = align(&[v], Matrix3::identity(), centroid(&v.target) - centroid(&v.source))?;
            Some(OwnMotion { forward: forward(r, t)?, inverse: (r, t), residual: v.residual(&r, &t) })
        })
        .collect();
    let mut members: Vec<usize> = (0..pairs.len()).filter(|&i| own[i].is_some()).collect();
    let mut scene = None;
    // At most two rounds: all objects, then those the first shared motion explains.
    for _ in 0..2 {
        if members.len() < 2 {
            scene = None;
            break;
        }
        let objects: Vec<&Views> = members.iter().filter_map(|&i| views[i].as_ref()).collect();
        let starts: Vec<(Matrix3<f64>, Vector3<f64>)> = members.iter().filter_map(|&i| own[i].as_ref().map(|o| o.inverse)).collect();
        let start_t = starts.iter().map(|s| s.1).sum::<Vector3<f64>>() / starts.len() as f64;
        let Some((r, t)) = mean_rotation(starts.iter().map(|s| s.0)).and_then(|start_r| align(&objects, start_r, start_t)) else {
            scene = None;
            break;
        };
        let explained: Vec<usize> = members
            .iter()
            .copied()
            .filter(|&i| match (&views[i], &own[i]) {
                (Some(v), Some(o)) => {
                    v.residual(&r, &t) <= SCENE_RESIDUAL_RATIO * o.residual + SCENE_RESIDUAL_SLACK_M
                }
                _ => false,
            })
            .collect();
        scene = forward(r, t).map(|m| (m, explained.clone()));
        if explained.len() == members.len() {
            break;
        }
        members = explained;
    }
    let scene = scene.filter(|(_, explained)| explained.len() >= 2);
    (0..pairs.len())
        .map(|i| match &scene {
            Some((scene, explained)) if explained.contains(&i) => {
                own[i].as_ref().map(|o| Carry::Scene { scene: *scene, own: o.forward })
            }
            _ => own[i].as_ref().map(|o| Carry::Own(o.forward)),
        })
        .collect()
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

    /// The camera-facing half of a cylinder's side (a mug's or a can's body seen from the
    /// side, axis along y): it looks the same turned about its axis.
    fn cylinder_surface(n: usize, centre: Vector3<f64>, rng: &mut ChaCha8Rng) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| {
                let (a, y) = (rng.random_range(-1.4f64..1.4), rng.random_range(-0.05..0.05));
                centre + Vector3::new(0.04 * a.sin(), y, -0.04 * a.cos())
            })
            .collect()
    }

    /// One object's own motion, as the tracker gets it for a lone object.
    fn cloud_motion(previous: &[Point3<f32>], current: &[Point3<f32>]) -> Option<Motion> {
        match scene_motions(&[(previous, current)])[..] {
            [Some(Carry::Own(m))] => Some(m),
            [None] => None,
            ref other => panic!("a lone object shares no scene motion: {other:?}"),
        }
    }

    fn angle_deg(r: &Matrix3<f64>) -> f64 {
        ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn objects_that_moved_with_the_camera_share_its_rotation_and_one_moved_by_hand_does_not() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let offset = |v: Vec<Vector3<f64>>, d: Vector3<f64>| v.into_iter().map(|p| p + d).collect::<Vec<_>>();
        // Two boxes and a cylinder apart on a table, and a box that a hand moves.
        let scene = |rng: &mut ChaCha8Rng| {
            vec![
                offset(box_surface(600, rng), Vector3::new(-0.15, 0.0, 0.0)),
                cylinder_surface(600, Vector3::new(0.0, 0.05, 0.75), rng),
                offset(box_surface(600, rng), Vector3::new(0.12, 0.03, 0.1)),
                offset(box_surface(600, rng), Vector3::new(0.0, -0.12, 0.05)),
            ]
        };
        let turn = Rotation3::from_euler_angles(0.004, 0.012, -0.006).into_inner();
        let shift = Vector3::new(-0.006, 0.002, 0.004);
        let before = scene(&mut rng);
        let mut after: Vec<Vec<Vector3<f64>>> = scene(&mut rng)
            .into_iter()
            .map(|o| o.iter().map(|p| turn * p + shift + Vector3::from_fn(|_, _| rng.random_range(-0.001..0.001))).collect())
            .collect();
        let hand = Vector3::new(0.02, 0.0, -0.01);
        after[3].iter_mut().for_each(|p| *p += hand);
        let (before, after): (Vec<_>, Vec<_>) = (before.iter().map(|o| points(o)).collect(), after.iter().map(|o| points(o)).collect());
        let pairs: Vec<CloudPair> = before.iter().zip(&after).map(|(b, a)| (b.as_slice(), a.as_slice())).collect();
        let carries = scene_motions(&pairs);
        for (i, carry) in carries.iter().take(3).enumerate() {
            let Some(Carry::Scene { scene, own }) = carry else { panic!("object {i} moved with the camera: {carry:?}") };
            let err = angle_deg(&(turn.transpose() * scene.rotation));
            assert!(err < 0.25, "object {i}: the shared rotation is off by {err}°");
            let centre = before[i].iter().map(|p| p.coords.cast::<f64>()).sum::<Vector3<f64>>() / before[i].len() as f64;
            let miss = (own.rotation * centre + own.translation - (turn * centre + shift)).norm();
            // The cylinder's own alignment may spin about its axis, which moves its
            // visible half's centroid a little.
            assert!(miss < 0.003, "object {i}: its own motion moves its centre wrongly by {miss} m");
        }
        let Some(Carry::Own(m)) = carries[3] else { panic!("the moved box is not the scene's: {:?}", carries[3]) };
        let centre = Vector3::new(0.05, -0.14, 0.75);
        let miss = (m.rotation * centre + m.translation - (turn * centre + shift + hand)).norm();
        assert!(miss < 0.002, "its own motion follows the hand, off by {miss} m");
        // One object alone has no scene to share a rotation with.
        assert!(matches!(scene_motions(&pairs[1..2])[..], [Some(Carry::Own(_))]));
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
        // A k-d tree of many identical points (a stuck sensor) is built and queried.
        let stuck = vec![Point3::new(0.0f32, 0.0, 0.7); 600];
        let m = cloud_motion(&stuck, &stuck).unwrap();
        assert!(m.translation.norm() < 1e-12);
        let pairs: Vec<CloudPair> = vec![(&stuck, &stuck), (&same, &same), (&nan, &same), (&[], &[])];
        let carries = scene_motions(&pairs);
        assert_eq!(carries.len(), 4);
        assert!(carries[2].is_none() && carries[3].is_none(), "{carries:?}");
    }
}
