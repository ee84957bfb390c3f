//! The final alignment: the rotation that makes the category prior fit the observed
//! points best, from the network's last estimate.
//!
//! The network refines the symmetric categories' rotation well and a mug's, laptop's or
//! camera's poorly: it does not read which way a handle or a lid points
//! (docs/training.md, "Session 18"). A rigid fit of the prior to the observed points
//! does read it, but it pulls the box onto the mean shape's surface, so its translation
//! is worse than the network's. The alignment therefore keeps the network's translation
//! and size and takes only the fitted rotation; how much of the fitted turn a category
//! applies is a share fitted on bags of training instances ([`crate::calibrate`]): most
//! of it for cans, laptops and mugs, a fifth to a third for bottles and cameras, none for
//! bowls. For the bodies of revolution only the tilt of the axis is applied: their points
//! say nothing about a turn about it.
//!
//! The fit is a robust ICP of the observed points onto the prior at the network's size,
//! in the object's frame, so the prior's k-d tree is built once (and matches mostly walk
//! a neighbour graph of the prior from the last iteration's): point-to-plane plus a
//! fading point-to-point term under a Geman-McClure kernel whose scale shrinks, six
//! degrees of freedom (the translation must be free: held at the network's centre, the
//! rotation absorbs the centre's error and a mug's turn is found half as often).

use super::sampling;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use crate::synth::surface;
use nalgebra::{Matrix3, Point3, Rotation3, SMatrix, SVector, Vector3};
use std::ops::AddAssign;

/// The alignment's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignConfig {
    /// Observed points used (every k-th of the ball's). A mug's handle is a few percent
    /// of its points: with 256 instead of 512 the bench's mug 5° fell from 85 to 66 %.
    pub points: usize,
    /// ICP iterations.
    pub iterations: usize,
    /// The first kernel scale, as a fraction of the size's norm.
    pub kernel_start: f64,
    /// The smallest kernel scale (metres).
    pub kernel_min_m: f64,
    /// The kernel scale's factor per iteration.
    pub kernel_decay: f64,
    /// Point-to-point weight at the first iteration (falls linearly to the last's).
    pub point_to_point: f64,
    /// Point-to-point weight at the last iteration.
    pub point_to_point_final: f64,
    /// Levenberg-Marquardt damping, per point.
    pub damping: f64,
    /// A fitted turn larger than this (degrees) is not used: it converged to another
    /// part of the shape, not to a correction of the network's estimate.
    pub max_turn_deg: f64,
}

impl Default for AlignConfig {
    fn default() -> Self {
        AlignConfig {
            points: 512,
            iterations: 40,
            kernel_start: 0.3,
            kernel_min_m: 0.01,
            kernel_decay: 0.95,
            point_to_point: 1.0,
            point_to_point_final: 0.3,
            damping: 1e-6,
            max_turn_deg: 45.0,
        }
    }
}

/// Neighbours per prior point in [`AlignPrior`]'s graph.
const GRAPH_K: usize = 12;

/// Every this many iterations the matches are exact (a k-d tree query); in between, each
/// observed point's match walks the prior's neighbour graph from its last match, which
/// costs a fraction of a query. A walk can stop short on a thin part it cannot reach
/// (a mug's handle seen from its body): exact matches every 10th iteration cost the
/// bench's mugs 2 points of 5°, every 5th none.
const EXACT_EVERY: usize = 5;

/// A category prior prepared for the alignment: unit-box points, their normals, and each
/// point's nearest neighbours.
#[derive(Debug, Clone)]
pub struct AlignPrior {
    points: Vec<Vector3<f64>>,
    normals: Vec<Vector3<f64>>,
    /// The [`GRAPH_K`] nearest other points of each point, in the unit box. Scaled to a
    /// size they are no longer exactly the nearest, but still a surface's neighbours,
    /// which is all a walk towards the nearest point needs.
    graph: Vec<[u32; GRAPH_K]>,
}

impl AlignPrior {
    /// Estimates the prior's normals and neighbour graph (once per prior).
    pub fn new(points: &[Vector3<f32>]) -> AlignPrior {
        let s = surface::estimate(points);
        let pts: Vec<Vector3<f64>> = points.iter().map(|p| p.cast()).collect();
        let graph = pts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let mut by: Vec<(f64, u32)> =
                    pts.iter().enumerate().filter(|(j, _)| *j != i).map(|(j, o)| ((o - p).norm_squared(), j as u32)).collect();
                let k = GRAPH_K.min(by.len());
                let mut out = [i as u32; GRAPH_K];
                if k > 0 {
                    by.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
                    for (slot, (_, j)) in out.iter_mut().zip(&by[..k]) {
                        *slot = *j;
                    }
                }
                out
            })
            .collect();
        AlignPrior { points: pts, normals: s.normals.iter().map(|n| n.cast()).collect(), graph }
    }
}

/// From prior point `j`, steps to the graph neighbour nearest `p` while one is nearer;
/// returns the point reached and its squared distance.
fn walk(model: &[Vector3<f64>], graph: &[[u32; GRAPH_K]], p: &Vector3<f64>, mut j: usize) -> (usize, f64) {
    let mut d = (model[j] - p).norm_squared();
    loop {
        let mut best = (j, d);
        for &n in &graph[j] {
            let dn = (model[n as usize] - p).norm_squared();
            if dn < best.1 {
                best = (n as usize, dn);
            }
        }
        if best.0 == j {
            return (j, d);
        }
        (j, d) = best;
    }
}

/// The object rotation (object axes into the camera frame) at which the prior, scaled
/// by `size` and centred where the fit puts it, best fits the object's cloud `cloud`
/// (camera frame), starting from `rotation` and `translation`.
///
/// The points used are those of the whole cloud within the release's ball
/// ([`sampling::RADIUS_FACTOR`] of the size's norm) around the *refined* centre, not the
/// network's sample: that was drawn around the initial centre, which can leave a mug's
/// handle outside the ball. `None` when the points or the estimate give no fit (too few
/// finite points, a degenerate system, a turn beyond [`AlignConfig::max_turn_deg`]).
pub fn aligned_rotation(
    cfg: &AlignConfig,
    prior: &AlignPrior,
    cloud: &[Point3<f32>],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    size: &Vector3<f64>,
) -> Option<Matrix3<f64>> {
    if prior.points.len() < 3 || !size.iter().all(|s| s.is_finite() && *s > 0.0) {
        return None;
    }
    let model: Vec<Vector3<f64>> = prior.points.iter().map(|p| p.component_mul(size)).collect();
    let normals: Vec<Vector3<f64>> =
        prior.normals.iter().map(|n| n.component_div(size).try_normalize(1e-12).unwrap_or_else(Vector3::z)).collect();
    let coords: Vec<[f64; 3]> = model.iter().map(|m| [m.x, m.y, m.z]).collect();
    let tree = ImmutableKdTree::new_from_slice(&coords).ok()?;
    // The ball's points in the object's frame at the network's estimate.
    let radius = (sampling::RADIUS_FACTOR * size.norm()).max(sampling::MIN_RADIUS_M);
    let inside: Vec<Vector3<f64>> = cloud
        .iter()
        .map(|o| o.coords.cast::<f64>() - translation)
        .filter(|d| d.norm() < radius)
        .map(|d| rotation.transpose() * d)
        .collect();
    let stride = inside.len().div_ceil(cfg.points.max(1)).max(1);
    let q: Vec<Vector3<f64>> = inside.into_iter().step_by(stride).collect();
    if q.len() < 6 {
        return None;
    }
    let mut matches = vec![0usize; q.len()];
    // (ra, ta) maps an observed point into the model's frame.
    let mut ra = Matrix3::identity();
    let mut ta = Vector3::zeros();
    let mut kernel = (cfg.kernel_start * size.norm()).max(cfg.kernel_min_m);
    let last = cfg.iterations.max(2) as f64 - 1.0;
    for k in 0..cfg.iterations {
        let a = k as f64 / last;
        let pp = cfg.point_to_point * (1.0 - a) + cfg.point_to_point_final * a;
        let k2 = kernel * kernel;
        let mut h = SMatrix::<f64, 6, 6>::zeros();
        let mut g = SVector::<f64, 6>::zeros();
        // The point-to-plane terms' upper triangle, and the point-to-point terms' sums.
        let mut upper = [0.0f64; 21];
        let (mut sw, mut swp, mut swpp) = (0.0, Vector3::zeros(), Matrix3::zeros());
        let exact = k % EXACT_EVERY == 0;
        for (qi, m) in q.iter().zip(matches.iter_mut()) {
            let p = ra * qi + ta;
            let (j, d2) = if exact {
                let nn = tree.query(&[p.x, p.y, p.z]).nearest_one::<SquaredEuclidean<f64>>().execute();
                (nn.item as usize, nn.distance)
            } else {
                walk(&model, &prior.graph, &p, *m)
            };
            *m = j;
            let e = p - model[j];
            let w = k2 * k2 / ((k2 + d2) * (k2 + d2));
            // A residual along `dir` moves by ω·(p × dir) + v·dir under p → p + ω × p + v.
            let n = &normals[j];
            let pn = p.cross(n);
            let jac = [pn.x, pn.y, pn.z, n.x, n.y, n.z];
            let r = w * n.dot(&e);
            let mut t = 0;
            for a in 0..6 {
                g[a] += r * jac[a];
                for b in a..6 {
                    upper[t] += w * jac[a] * jac[b];
                    t += 1;
                }
            }
            // The three axis residuals, summed over the points at the end:
            // Σ_d (p × d)(p × d)ᵀ = |p|² I − p pᵀ, Σ_d (p × d) dᵀ = [p]×, Σ_d d dᵀ = I,
            // Σ_d (d·e)(p × d) = p × e.
            let wp = w * pp;
            sw += wp;
            swp += wp * p;
            swpp += wp * p * p.transpose();
            let pe = p.cross(&e);
            g += wp * SVector::<f64, 6>::new(pe.x, pe.y, pe.z, e.x, e.y, e.z);
        }
        let mut t = 0;
        for a in 0..6 {
            for b in a..6 {
                h[(a, b)] = upper[t];
                h[(b, a)] = upper[t];
                t += 1;
            }
        }
        let rr = Matrix3::identity() * swpp.trace() - swpp;
        let rt = swp.cross_matrix();
        h.fixed_view_mut::<3, 3>(0, 0).add_assign(&rr);
        h.fixed_view_mut::<3, 3>(0, 3).add_assign(&rt);
        h.fixed_view_mut::<3, 3>(3, 0).add_assign(&rt.transpose());
        h.fixed_view_mut::<3, 3>(3, 3).add_assign(&(Matrix3::identity() * sw));
        for i in 0..6 {
            h[(i, i)] += cfg.damping * q.len() as f64;
        }
        let delta = -h.cholesky()?.solve(&g);
        if !delta.iter().all(|d| d.is_finite()) {
            // Huge or degenerate coordinates: no fit, rather than a k-d tree query at NaN.
            return None;
        }
        let turn = Rotation3::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2])).into_inner();
        ra = turn * ra;
        ta = turn * ta + Vector3::new(delta[3], delta[4], delta[5]);
        kernel = (kernel * cfg.kernel_decay).max(cfg.kernel_min_m);
    }
    // o = R q + t and model ≈ ra q + ta, so the model's axes are R raᵀ in the camera frame.
    let out = rotation * ra.transpose();
    let angle = Rotation3::from_matrix_unchecked(ra).angle().to_degrees();
    (out.iter().all(|v| v.is_finite()) && angle <= cfg.max_turn_deg).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An L-shaped "mug" of a cylinder and a box handle: points on its surface.
    fn shape() -> Vec<Vector3<f32>> {
        let mut pts = Vec::new();
        for i in 0..48 {
            let a = i as f32 / 48.0 * std::f32::consts::TAU;
            for k in 0..12 {
                let y = -0.5 + k as f32 / 11.0;
                pts.push(Vector3::new(0.3 * a.cos(), y, 0.3 * a.sin()));
            }
        }
        for k in 0..10 {
            for l in 0..6 {
                pts.push(Vector3::new(0.3 + 0.02 * l as f32, -0.25 + 0.05 * k as f32, 0.0));
            }
        }
        pts
    }

    fn turn(axis: Vector3<f64>, deg: f64) -> Matrix3<f64> {
        Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians()).into_inner()
    }

    #[test]
    fn finds_the_turn_about_the_axis_that_a_handle_shows() {
        let unit = shape();
        let prior = AlignPrior::new(&unit);
        let size = Vector3::new(0.12, 0.1, 0.12);
        let truth = turn(Vector3::new(0.2, 1.0, 0.1), 30.0);
        let t = Vector3::new(0.05, -0.02, 0.8);
        // The observed points: the object at the truth, its camera-facing half.
        let observed: Vec<Point3<f32>> = unit
            .iter()
            .map(|p| truth * p.cast::<f64>().component_mul(&size) + t)
            .filter(|o| o.z < t.z + 0.01)
            .map(|o| Point3::from(o.cast()))
            .collect();
        // The estimate: 9° off about the axis, its centre 5 mm off.
        let start = turn(Vector3::y(), 9.0) * truth;
        let r = aligned_rotation(&AlignConfig::default(), &prior, &observed, &start, &(t + Vector3::new(0.005, 0.0, 0.0)), &size)
            .expect("a fit");
        let err = Rotation3::from_matrix_unchecked(r.transpose() * truth).angle().to_degrees();
        assert!(err < 1.5, "{err}° from the truth (started 9° off)");
    }

    #[test]
    fn unusable_input_gives_no_rotation() {
        let prior = AlignPrior::new(&shape());
        let cfg = AlignConfig::default();
        let (r, t, s) = (Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0), Vector3::repeat(0.1));
        assert_eq!(aligned_rotation(&cfg, &prior, &[], &r, &t, &s), None);
        let nan = vec![Point3::new(f32::NAN, 0.0, 1.0); 300];
        assert_eq!(aligned_rotation(&cfg, &prior, &nan, &r, &t, &s), None);
        let far = vec![Point3::new(0.0, 0.0, 3.0f32); 300];
        assert_eq!(aligned_rotation(&cfg, &prior, &far, &r, &t, &s), None, "no point in the ball");
        let same = vec![Point3::new(0.0, 0.0, 1.0f32); 300];
        if let Some(r) = aligned_rotation(&cfg, &prior, &same, &r, &t, &s) {
            assert!(r.iter().all(|v| v.is_finite()));
        }
        let huge = vec![Point3::new(1e30f32, -1e30, 1.0); 300];
        let big = Vector3::repeat(1e31);
        for (cloud, t, s) in [(&huge, Vector3::new(1e30, -1e30, 1.0), big), (&same, t, Vector3::repeat(f64::MAX / 4.0))] {
            if let Some(r) = aligned_rotation(&cfg, &prior, cloud, &r, &t, &s) {
                assert!(r.iter().all(|v| v.is_finite()), "extreme coordinates give a finite rotation or none");
            }
        }
        let pts: Vec<Point3<f32>> = shape().iter().map(|p| Point3::from(p * 0.1 + Vector3::new(0.0, 0.0, 1.0))).collect();
        assert_eq!(aligned_rotation(&cfg, &prior, &pts, &r, &t, &Vector3::new(0.1, 0.0, 0.1)), None, "zero size");
    }
}
