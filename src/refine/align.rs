//! The final alignment: the rotation that makes the category prior fit the observed
//! points best, from the network's last estimate.
//!
//! The network refines the symmetric categories' rotation well and a mug's, laptop's or
//! camera's poorly: it does not read which way a handle or a lid points
//! (docs/training.md, "Session 18"). A rigid fit of the prior to the observed points
//! does read it, but it pulls the box onto the mean shape's surface, so its centre alone
//! is no better than the network's translation. The alignment therefore keeps the
//! network's size, takes a share of the fitted turn and a share of the fitted centre's
//! shift, both fitted on bags of training instances ([`crate::calibrate`]): of the turn
//! nearly all for cans and laptops, 0.94 for mugs, 0.78 for cameras, none for bottles and
//! bowls; of the shift about half for cans, laptops and mugs and 0.16 for cameras, whose
//! errors are partly independent of the network's (a laptop's translation head reads
//! little more than the centroid: docs/training.md, "Session 15"). For the bodies of
//! revolution only the tilt of the axis is applied: their points say nothing about a
//! turn about it.
//!
//! The fit is a robust ICP of the observed points onto the prior, in the object's frame
//! (matches are k-d tree queries every few iterations and in between walk a neighbour
//! graph of the prior from the last match): point-to-plane plus a fading point-to-point
//! term under a Geman-McClure kernel whose scale shrinks, over the rotation, the
//! translation and a per-axis scale of the prior from the network's size. The translation
//! must be free: held at the network's centre, the rotation absorbs the centre's error
//! and a mug's turn is found half as often. So must the scale: an instance is not the
//! mean shape, and held at one size the prior's walls sit off the points and tilt the fit.
//! For the same reason a mug's fit also fits a taper ([`AlignConfig::taper`]), and, as
//! its walls are thin, matches the points to the side of the prior the camera sees
//! ([`AlignConfig::visibility`]).

use super::gains::Gain;
use super::sampling;
use crate::geometry::Category;
#[cfg(target_arch = "x86_64")]
use crate::model::CpuMode;
use crate::priors::Priors;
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
    /// Every this many iterations the matches are exact (a k-d tree query, and the
    /// visible side is found again); in between, each observed point's match walks the
    /// prior's neighbour graph from its last match, which costs a fraction of a query. A
    /// walk can stop short on a thin part it cannot reach (a mug's handle seen from its
    /// body): exact matches every 10th iteration cost the bench's mugs 2 points of 5°,
    /// every 5th none.
    pub exact_every: usize,
    /// ICP iterations. 25 with the kernel shrinking by 0.92 fit the train bags as well as
    /// 40 with 0.95 (mean truncated rotation error after the fitted shares, summed over
    /// the categories: 21.6° both) at five eighths of the cost.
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
    /// Fit a per-axis scale of the prior as well: an instance is not the mean shape, and
    /// held at the network's size the prior's surfaces sit off the points and tilt the
    /// fit. With the whole turn on the three bags of train instances, the share of
    /// cameras within 5° rose from 5–13 % to 16–22 %, of mugs from 43–51 % to 50–53 %
    /// (`examples/align_probe.rs`).
    pub estimate_scale: bool,
    /// Weight of the pull of the log-scale towards the network's size, per point and
    /// relative to |s|² (the ICP baseline's).
    pub scale_prior: f64,
    /// Fit a taper of the prior too (with the scale): its x and z widths grow linearly
    /// with height, by a factor 1 + τ·y over the unit box. A mug's body that widens
    /// towards its rim, fitted by an untapered mean shape from one side, tilts the fitted
    /// axis by about the taper's angle (docs/training.md, "Session 21").
    pub taper: bool,
    /// Weight of the pull of the taper towards 0, per point and relative to |s|². With
    /// the visible side matched, the train bags' mugs within 5° at the whole turn were
    /// 70.5 % (mean of three bags) at 1e-3, 79.6 % at 1e-4 and 80.0 % at 1e-5.
    pub taper_prior: f64,
    /// Match the points only to the prior's points that the camera sees at the current
    /// fit ([`visible_from`]): otherwise the observed front of a thin wall is pulled
    /// onto the far wall's inside, or onto the back of the shape.
    pub visibility: bool,
    /// A fitted turn larger than this (degrees) is not used: it converged to another
    /// part of the shape, not to a correction of the network's estimate.
    pub max_turn_deg: f64,
}

impl AlignConfig {
    /// The settings a category's alignment uses: the defaults, with the taper fitted for
    /// mugs, whose bodies widen towards the rim by 1–15° (the REAL275 models), and their
    /// points matched to the visible side of the prior only, which a mug's thin walls
    /// need, with 1024 points over 40 iterations and the kernel shrinking by 0.95 (the
    /// train bags' mugs within 5° at the whole turn, mean of the three: 80.0 % with 512
    /// points, 25 iterations and 0.92; 82.4 % with 512 and 40; 82.0 % with 1024 and 25;
    /// 84.9 % so). A camera's fit loses with visibility (docs/training.md, "Session 22").
    pub fn of_category(category: Category) -> AlignConfig {
        if category != Category::Mug {
            return AlignConfig::default();
        }
        AlignConfig { taper: true, visibility: true, points: 1024, iterations: 40, kernel_decay: 0.95, ..AlignConfig::default() }
    }

    /// The fit's work in point-iterations, to schedule the longest fits first.
    pub fn work(&self) -> usize {
        self.points.saturating_mul(self.iterations)
    }
}

impl Default for AlignConfig {
    fn default() -> Self {
        AlignConfig {
            points: 512,
            exact_every: 5,
            iterations: 25,
            kernel_start: 0.3,
            kernel_min_m: 0.01,
            kernel_decay: 0.92,
            point_to_point: 1.0,
            point_to_point_final: 0.3,
            damping: 1e-6,
            estimate_scale: true,
            scale_prior: 0.001,
            taper: false,
            taper_prior: 1e-5,
            visibility: false,
            max_turn_deg: 45.0,
        }
    }
}

/// The largest taper fitted ([`AlignConfig::taper`]): the widths at the unit box's top
/// and bottom differ by at most this factor of the middle's.
const MAX_TAPER: f64 = 1.0;

/// Neighbours per prior point in [`AlignPrior`]'s graph.
const GRAPH_K: usize = 12;

/// A fitted alignment and how well each end explains the points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// The fitted object rotation (object axes into the camera frame).
    pub rotation: Matrix3<f64>,
    /// The angle of the fitted turn (degrees).
    pub turn_deg: f64,
    /// How far the fit moved the centre (metres).
    pub shift_m: f64,
    /// The fitted centre (camera frame): where the shape's box centre lies at the fit; the
    /// refiner applies a category's share of the shift to it ([`super::gains::StepGains::align_centre`]).
    pub translation: Vector3<f64>,
    /// Share of the points within [`AlignConfig::kernel_min_m`] of the prior at the
    /// network's estimate.
    pub inliers_before: f64,
    /// The same share at the last iteration's matches.
    pub inliers_after: f64,
    /// The mean robust residual at the last iteration's matches, d² / (d² + σ²) with σ =
    /// [`AlignConfig::kernel_min_m`]: 0 when every point lies on the prior, 1 when none is
    /// near it. Fits of different shapes to one cloud compare by it.
    pub cost: f64,
}

/// Of several fits of different shapes to one cloud, the one that explains the points
/// best (the lowest [`Alignment::cost`]), with its index; `None` if none fitted.
pub fn best_fit(fits: impl IntoIterator<Item = (usize, Option<Alignment>)>) -> Option<(usize, Alignment)> {
    fits.into_iter().filter_map(|(i, a)| Some((i, a?))).min_by(|a, b| a.1.cost.total_cmp(&b.1.cost).then(a.0.cmp(&b.0)))
}

/// The fit the alignment uses, of the prior's (`prior`) and the instance shapes' best
/// (`shape`, [`best_fit`]): the shape's when its cost is lower than the prior's by more
/// than `margin`, else the prior's. A shape that barely explains the points better than
/// the mean shape is as likely another instance's frame as this one's; the margin is
/// fitted per category by [`crate::calibrate`].
pub fn chosen_fit(prior: Option<Alignment>, shape: Option<(usize, Alignment)>, margin: f64) -> Option<(usize, Alignment)> {
    match (prior, shape) {
        (Some(p), Some((k, s))) => Some(if s.cost < p.cost - margin { (k, s) } else { (0, p) }),
        (Some(p), None) => Some((0, p)),
        (None, shape) => shape,
    }
}

/// Starts of the twist search ([`twist_alternative`]): the network's rotation and this
/// many turns about the object's y axis in all, evenly spaced (45° apart: within the
/// fit's [`AlignConfig::max_turn_deg`] of every twist).
pub const TWIST_STARTS: usize = 8;

/// Observed points and iterations of a twist start's screening fit: a tenth of a mug's
/// full fit, enough to rank the starts (docs/training.md, "Session 26").
pub const TWIST_SCREEN: (usize, usize) = (256, 15);

/// The screening fit's settings for a category's full fit `cfg`.
pub fn twist_screen(cfg: &AlignConfig) -> AlignConfig {
    AlignConfig { points: TWIST_SCREEN.0, iterations: TWIST_SCREEN.1, ..*cfg }
}

/// `rotation` turned about its own y axis by the `k`-th of the [`TWIST_STARTS`] turns
/// (`k` = 0: `rotation` itself, the plain fit's start).
pub fn twist_start(rotation: &Matrix3<f64>, k: usize) -> Matrix3<f64> {
    if k == 0 {
        return *rotation;
    }
    let angle = k as f64 * std::f64::consts::TAU / TWIST_STARTS as f64;
    rotation * Rotation3::from_axis_angle(&Vector3::y_axis(), angle).matrix()
}

/// The twist search's alternative to the fit from the network's rotation: a mug is a body
/// of revolution but for its handle, so a fit started at a wrong turn about its axis
/// finds no slope towards the handle across the body and stays there. Each of the other
/// [`TWIST_STARTS`] − 1 turns of `rotation` about the object's y axis gets a screening
/// fit ([`twist_screen`]); the one with the lowest cost ([`best_fit`]) is fitted in full.
/// Returns that start's index `k` (its rotation is [`twist_start`], which the turn's
/// share is applied from) and its full fit; `None` when no start fits. The plain fit is
/// index 0, so [`chosen_fit`] with a margin chooses between the two.
pub fn twist_alternative(
    cfg: &AlignConfig,
    prior: &AlignPrior,
    cloud: &[Point3<f32>],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    size: &Vector3<f64>,
) -> Option<(usize, Alignment)> {
    let screen = twist_screen(cfg);
    let fit = |c: &AlignConfig, k: usize| aligned_rotation(c, prior, cloud, &twist_start(rotation, k), translation, size);
    let (k, _) = best_fit((1..TWIST_STARTS).map(|k| (k, fit(&screen, k))))?;
    Some((k, fit(cfg, k)?))
}

/// Of the fits of a category's shapes, each with its index (0: the prior), the one the
/// alignment uses ([`chosen_fit`] of the prior's and the others' [`best_fit`]).
pub fn chosen_among(fits: &[(usize, Option<Alignment>)], margin: f64) -> Option<(usize, Alignment)> {
    let prior = fits.iter().find(|f| f.0 == 0).and_then(|f| f.1);
    chosen_fit(prior, best_fit(fits.iter().filter(|f| f.0 > 0).copied()), margin)
}

/// [`aligned_rotation`] for the prior (`shapes[0]`) and each instance shape after it,
/// keeping the [`chosen_among`] with `margin`; the index is into `shapes`.
pub fn aligned_rotation_among(
    cfg: &AlignConfig,
    shapes: &[&AlignPrior],
    margin: f64,
    cloud: &[Point3<f32>],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    size: &Vector3<f64>,
) -> Option<(usize, Alignment)> {
    let fits: Vec<(usize, Option<Alignment>)> =
        shapes.iter().enumerate().map(|(i, s)| (i, aligned_rotation(cfg, s, cloud, rotation, translation, size))).collect();
    chosen_among(&fits, margin)
}

/// A category prior (or an instance shape) prepared for the alignment: unit-box points,
/// their normals, and each point's nearest neighbours.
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
    /// The shapes the alignment fits for `category`: its prior, then, with `instances`,
    /// each of its instance shapes (`None` without a prior).
    pub fn of_category(priors: &Priors, category: Category, instances: bool) -> Option<Vec<AlignPrior>> {
        let mut shapes = vec![AlignPrior::new(priors.get(category)?)];
        if instances {
            shapes.extend(priors.shapes(category).iter().map(|s| AlignPrior::new(&s.points)));
        }
        Some(shapes)
    }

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

/// From prior point `j`, steps to the graph neighbour nearest `p` while one is nearer,
/// over the points `seen` marks (all without it); returns the point reached and its
/// squared distance.
#[inline(always)]
fn walk(model: &[Vector3<f64>], graph: &[[u32; GRAPH_K]], seen: Option<&[bool]>, p: &Vector3<f64>, mut j: usize) -> (usize, f64) {
    let mut d = (model[j] - p).norm_squared();
    loop {
        let mut best = (j, d);
        for &n in &graph[j] {
            if seen.is_some_and(|v| !v[n as usize]) {
                continue;
            }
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

/// Fewer visible points than this (an estimate that puts the camera inside or beside the
/// shape): all of them are matched.
const MIN_VISIBLE: usize = 20;

/// Which of the posed prior's points `model` a camera at `eye` (same frame) sees: a
/// depth buffer over the shape's view, about √(n/4) cells across its wider side, so a
/// cell holds a few front-surface points of a 1024-point prior; a point is seen when it
/// lies within 1½ cells' width of its cell's nearest point (a wall's thickness and a
/// sloped surface's depth within a cell, not the far wall behind it). All points when
/// the view is degenerate.
fn visible_from(model: &[Vector3<f64>], eye: &Vector3<f64>) -> Vec<bool> {
    let n = model.len();
    let all = || vec![true; n];
    let centre = model.iter().sum::<Vector3<f64>>() / n.max(1) as f64;
    let Some(axis) = (centre - eye).try_normalize(1e-12) else { return all() };
    let side = if axis.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = axis.cross(&side).normalize();
    let e2 = axis.cross(&e1);
    let mut view = Vec::with_capacity(n);
    for m in model {
        let v = m - eye;
        let z = v.dot(&axis);
        if !(z > 0.0 && z.is_finite()) {
            return all();
        }
        view.push((v.dot(&e1) / z, v.dot(&e2) / z, z));
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for &(u, w, _) in &view {
        lo = [lo[0].min(u), lo[1].min(w)];
        hi = [hi[0].max(u), hi[1].max(w)];
    }
    let across = ((n as f64 / 4.0).sqrt().ceil() as usize).max(1);
    let cell = (hi[0] - lo[0]).max(hi[1] - lo[1]) / across as f64;
    if !(cell > 0.0 && cell.is_finite()) {
        return all();
    }
    let at = |u: f64, w: f64| {
        let i = (((u - lo[0]) / cell) as usize).min(across);
        let j = (((w - lo[1]) / cell) as usize).min(across);
        i * (across + 1) + j
    };
    let mut nearest = vec![f64::INFINITY; (across + 1) * (across + 1)];
    for &(u, w, z) in &view {
        let c = &mut nearest[at(u, w)];
        *c = c.min(z);
    }
    let depth = (centre - eye).norm();
    let margin = 1.5 * cell * depth;
    let seen: Vec<bool> = view.iter().map(|&(u, w, z)| z <= nearest[at(u, w)] + margin).collect();
    if seen.iter().filter(|v| **v).count() < MIN_VISIBLE {
        all()
    } else {
        seen
    }
}

/// The rotation the refiner applies after the fit: `share` of the turn from `rotation`
/// (the network's last) to `fitted`, turned like a step's rotation gain (which is how
/// [`crate::calibrate`] fits the share). A body of revolution's points say nothing about
/// its turn about the axis, so for those categories only the turn that tilts the axis
/// counts.
pub fn applied_rotation(category: Category, rotation: &Matrix3<f64>, fitted: &Matrix3<f64>, share: f64) -> Matrix3<f64> {
    let target = if category.is_y_symmetric() {
        let swing = Rotation3::rotation_between(&(rotation * Vector3::y()), &(fitted * Vector3::y())).unwrap_or_else(Rotation3::identity);
        swing.into_inner() * rotation
    } else {
        *fitted
    };
    let (t, s) = (Vector3::zeros(), Vector3::repeat(1.0));
    Gain { rotation: share, ..Gain::ONE }.apply(rotation, &t, &s, &(target * rotation.transpose()), &t, &s).0
}

/// One iteration's fixed state: where the points are, what they match, and the weights.
struct Pass<'a> {
    ra: &'a Matrix3<f64>,
    ta: &'a Vector3<f64>,
    model: &'a [Vector3<f64>],
    normals: &'a [Vector3<f64>],
    /// The model points the tree holds, when only the visible ones are matched: tree
    /// items index this list.
    seen_index: &'a [usize],
    /// Which model points are visible (None: all are matched).
    seen: Option<&'a [bool]>,
    tree: &'a ImmutableKdTree<f64, 3>,
    exact: bool,
    /// The kernel scale, squared.
    k2: f64,
    /// The point-to-point weight.
    pp: f64,
    /// The inlier distance, squared.
    near2: f64,
    /// Whether to count the inliers and sum the cost (the first and last iterations
    /// report them).
    tally: bool,
    scale: bool,
    /// The prior's size at the current scale, when the taper is fitted.
    taper: Option<Vector3<f64>>,
}

/// The fit's unknowns: the turn (3), the shift (3), the log-scale per axis (3) and the
/// taper (1).
const DOF: usize = 10;

/// How a unit-box prior point moves with the taper τ at the prior's size `scaled`
/// (∂m/∂τ of [`shaped`]).
fn taper_direction(p: &Vector3<f64>, scaled: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(scaled.x * p.x * p.y, 0.0, scaled.z * p.z * p.y)
}

/// A unit-box prior point at size `scaled` and taper `tau`.
fn shaped(p: &Vector3<f64>, scaled: &Vector3<f64>, tau: f64) -> Vector3<f64> {
    let widen = 1.0 + tau * p.y;
    Vector3::new(scaled.x * p.x * widen, scaled.y * p.y, scaled.z * p.z * widen)
}

/// A unit-box normal `n` at point `p` after [`shaped`]: J⁻ᵀ n for the map's Jacobian J
/// (its y column holds the taper's shear), normalised.
fn shaped_normal(n: &Vector3<f64>, p: &Vector3<f64>, scaled: &Vector3<f64>, tau: f64) -> Vector3<f64> {
    let widen = 1.0 + tau * p.y;
    let x = n.x / (scaled.x * widen);
    let z = n.z / (scaled.z * widen);
    let y = (n.y - scaled.x * p.x * tau * x - scaled.z * p.z * tau * z) / scaled.y;
    Vector3::new(x, y, z).try_normalize(1e-12).unwrap_or_else(Vector3::z)
}

/// One iteration's sums of the normal equations.
struct Sums {
    h: SMatrix<f64, DOF, DOF>,
    g: SVector<f64, DOF>,
    /// The point-to-plane terms, all of the square (rows of fixed length vectorise;
    /// an upper triangle's do not), with every unknown's column even where the fit holds
    /// it still: that unknown's row of the system is then never read.
    plane: [[f64; DOF]; DOF],
    /// The point-to-point terms' weights, weighted points and weighted outer products.
    sw: f64,
    swp: Vector3<f64>,
    swpp: Matrix3<f64>,
    /// Points within the inlier distance of their match (when the pass tallies).
    near: usize,
    /// Σ d² / (d² + σ²) at the inlier distance σ (when the pass tallies).
    cost: f64,
}

impl Default for Sums {
    fn default() -> Sums {
        Sums {
            h: SMatrix::zeros(),
            g: SVector::zeros(),
            plane: [[0.0; DOF]; DOF],
            sw: 0.0,
            swp: Vector3::zeros(),
            swpp: Matrix3::zeros(),
            near: 0,
            cost: 0.0,
        }
    }
}

impl Pass<'_> {
    /// Matches `q` (updating each point's last match in `matches`) and sums their terms,
    /// compiled for the widest vectors the process's [`CpuMode`] allows: the sums are
    /// rows of ten products each, which the baseline target runs two lanes at a time.
    /// No level fuses a product with its sum, so every level's sums are the same bits.
    fn sums(&self, prior: &AlignPrior, q: &[Vector3<f64>], matches: &mut [usize]) -> Sums {
        #[cfg(target_arch = "x86_64")]
        match CpuMode::default() {
            // SAFETY: `CpuMode::default` is a mode the CPU supports, and Amx implies AVX-512F.
            CpuMode::Avx512 | CpuMode::Amx => return unsafe { self.sums_avx512(prior, q, matches) },
            // SAFETY: as above.
            CpuMode::Avx2 => return unsafe { self.sums_avx2(prior, q, matches) },
            CpuMode::Portable => {}
        }
        self.sums_in(prior, q, matches)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn sums_avx512(&self, prior: &AlignPrior, q: &[Vector3<f64>], matches: &mut [usize]) -> Sums {
        self.sums_in(prior, q, matches)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn sums_avx2(&self, prior: &AlignPrior, q: &[Vector3<f64>], matches: &mut [usize]) -> Sums {
        self.sums_in(prior, q, matches)
    }

    #[inline(always)]
    fn sums_in(&self, prior: &AlignPrior, q: &[Vector3<f64>], matches: &mut [usize]) -> Sums {
        let mut s = Sums::default();
        for (qi, m) in q.iter().zip(matches.iter_mut()) {
            let p = self.ra * qi + self.ta;
            let (j, d2) = if self.exact {
                let nn = self.tree.query(&[p.x, p.y, p.z]).nearest_one::<SquaredEuclidean<f64>>().execute();
                let item = nn.item as usize;
                (if self.seen.is_some() { self.seen_index[item] } else { item }, nn.distance)
            } else {
                walk(self.model, &prior.graph, self.seen, &p, *m)
            };
            *m = j;
            if self.tally {
                s.near += usize::from(d2 < self.near2);
                s.cost += d2 / (d2 + self.near2);
            }
            let mj = &self.model[j];
            let e = p - mj;
            let k2 = self.k2;
            let w = k2 * k2 / ((k2 + d2) * (k2 + d2));
            // A residual along `dir` moves by ω·(p × dir) + v·dir under p → p + ω × p + v,
            // and by −dir_a·m_a under a change of axis a's log-scale.
            let n = &self.normals[j];
            let pn = p.cross(n);
            let tj = self.taper.map_or_else(Vector3::zeros, |scaled| taper_direction(&prior.points[j], &scaled));
            let jac = [pn.x, pn.y, pn.z, n.x, n.y, n.z, -n.x * mj.x, -n.y * mj.y, -n.z * mj.z, -n.dot(&tj)];
            let r = w * n.dot(&e);
            for (a, row) in s.plane.iter_mut().enumerate() {
                s.g[a] += r * jac[a];
                let wa = w * jac[a];
                for (h, jb) in row.iter_mut().zip(&jac) {
                    *h += wa * jb;
                }
            }
            // The three axis residuals, summed over the points at the end:
            // Σ_d (p × d)(p × d)ᵀ = |p|² I − p pᵀ, Σ_d (p × d) dᵀ = [p]×, Σ_d d dᵀ = I,
            // Σ_d (d·e)(p × d) = p × e.
            let wp = w * self.pp;
            s.sw += wp;
            s.swp += wp * p;
            s.swpp += wp * p * p.transpose();
            let pe = p.cross(&e);
            s.g.fixed_rows_mut::<6>(0).add_assign(&(wp * SVector::<f64, 6>::new(pe.x, pe.y, pe.z, e.x, e.y, e.z)));
            if self.scale {
                // Axis d's residual e_d alone depends on log-scale d, through −m_d.
                for d in 0..3 {
                    let axis = Vector3::ith(d, 1.0);
                    let pd = p.cross(&axis);
                    let c = -wp * mj[d];
                    for i in 0..3 {
                        s.h[(i, 6 + d)] += c * pd[i];
                    }
                    s.h[(3 + d, 6 + d)] += c;
                    s.h[(6 + d, 6 + d)] += wp * mj[d] * mj[d];
                    s.g[6 + d] += c * e[d];
                }
            }
            if self.taper.is_some() {
                // Axis d's residual moves by −t_d under the taper; Σ_d t_d (p × d) = p × t.
                let pt = p.cross(&tj);
                for i in 0..3 {
                    s.h[(i, 9)] -= wp * pt[i];
                    s.h[(3 + i, 9)] -= wp * tj[i];
                    s.h[(6 + i, 9)] += wp * mj[i] * tj[i];
                }
                s.h[(9, 9)] += wp * tj.norm_squared();
                s.g[9] -= wp * tj.dot(&e);
            }
        }
        s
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
) -> Option<Alignment> {
    if prior.points.len() < 3 || !size.iter().all(|s| s.is_finite() && *s > 0.0) {
        return None;
    }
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
    // (ra, ta) maps an observed point into the model's frame; the model is the prior at
    // `size` times exp(log_scale) per axis.
    let mut ra = Matrix3::identity();
    let mut ta = Vector3::zeros();
    let mut log_scale = Vector3::<f64>::zeros();
    // The prior's size at the current log-scale.
    let mut scaled = *size;
    let mut tau = 0.0;
    let taper = cfg.estimate_scale && cfg.taper;
    // The prior at the current scale: set here, and after each step when the scale is fitted.
    let mut model: Vec<Vector3<f64>> = prior.points.iter().map(|p| p.component_mul(size)).collect();
    let mut normals: Vec<Vector3<f64>> = Vec::with_capacity(prior.points.len());
    let mut tree = None;
    // The camera's centre in the object's frame at the network's estimate.
    let eye = -(rotation.transpose() * translation);
    let (mut seen, mut seen_index) = (Vec::new(), Vec::new());
    let dof = match (cfg.estimate_scale, taper) {
        (false, _) => 6,
        (true, false) => 9,
        (true, true) => DOF,
    };
    // The pull of the scale towards the network's size, relative to the data terms'
    // curvature (points × |s|²), as the ICP baseline weighs it.
    let scale_pull = cfg.scale_prior * q.len() as f64 * size.norm_squared();
    let taper_pull = cfg.taper_prior * q.len() as f64 * size.norm_squared();
    let mut kernel = (cfg.kernel_start * size.norm()).max(cfg.kernel_min_m);
    let last = cfg.iterations.max(2) as f64 - 1.0;
    let near2 = cfg.kernel_min_m * cfg.kernel_min_m;
    let (mut inliers_before, mut inliers_after, mut last_cost) = (0usize, 0usize, 0.0);
    for k in 0..cfg.iterations {
        let a = k as f64 / last;
        let pp = cfg.point_to_point * (1.0 - a) + cfg.point_to_point_final * a;
        let k2 = kernel * kernel;
        let exact = k % cfg.exact_every.max(1) == 0;
        if k == 0 || ((cfg.estimate_scale || cfg.visibility) && exact) {
            if k == 0 || cfg.estimate_scale {
                normals.clear();
                normals.extend(prior.normals.iter().zip(&prior.points).map(|(n, p)| shaped_normal(n, p, &scaled, tau)));
            }
            let coords: Vec<[f64; 3]> = if cfg.visibility {
                seen = visible_from(&model, &(ra * eye + ta));
                seen_index.clear();
                seen_index.extend((0..model.len()).filter(|&j| seen[j]));
                seen_index.iter().map(|&j| [model[j].x, model[j].y, model[j].z]).collect()
            } else {
                model.iter().map(|m| [m.x, m.y, m.z]).collect()
            };
            tree = Some(ImmutableKdTree::new_from_slice(&coords).ok()?);
        }
        let tree = tree.as_ref()?;
        let tally = k == 0 || k + 1 == cfg.iterations;
        let at = Pass {
            ra: &ra,
            ta: &ta,
            model: &model,
            normals: &normals,
            seen_index: &seen_index,
            seen: cfg.visibility.then_some(seen.as_slice()),
            tree,
            exact,
            k2,
            pp,
            near2,
            tally,
            scale: cfg.estimate_scale,
            taper: taper.then_some(scaled),
        };
        let Sums { mut h, mut g, plane, sw, swp, swpp, near, cost } = at.sums(prior, &q, &mut matches);
        if k == 0 {
            inliers_before = near;
        }
        if k + 1 == cfg.iterations {
            inliers_after = near;
            last_cost = cost;
        }
        for a in 0..dof {
            for b in a..dof {
                h[(a, b)] += plane[a][b];
            }
        }
        let rr = Matrix3::identity() * swpp.trace() - swpp;
        let rt = swp.cross_matrix();
        h.fixed_view_mut::<3, 3>(0, 0).add_assign(&rr);
        h.fixed_view_mut::<3, 3>(0, 3).add_assign(&rt);
        h.fixed_view_mut::<3, 3>(3, 3).add_assign(&(Matrix3::identity() * sw));
        for a in 0..dof {
            h[(a, a)] += cfg.damping * q.len() as f64;
            for b in a + 1..dof {
                h[(b, a)] = h[(a, b)];
            }
        }
        let delta: SVector<f64, DOF> = if cfg.estimate_scale {
            for d in 0..3 {
                h[(6 + d, 6 + d)] += scale_pull;
                g[6 + d] += scale_pull * log_scale[d];
            }
            if taper {
                h[(9, 9)] += taper_pull;
                g[9] += taper_pull * tau;
            } else {
                // An unknown that nothing moves: its step is 0.
                h[(9, 9)] = 1.0;
                g[9] = 0.0;
            }
            -h.cholesky()?.solve(&g)
        } else {
            let d6 = -h.fixed_view::<6, 6>(0, 0).into_owned().cholesky()?.solve(&g.fixed_rows::<6>(0).into_owned());
            SVector::<f64, DOF>::from_iterator(d6.iter().copied().chain([0.0; DOF - 6]))
        };
        if !delta.iter().all(|d| d.is_finite()) {
            // Huge or degenerate coordinates: no fit, rather than a k-d tree query at NaN.
            return None;
        }
        let turn = Rotation3::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2])).into_inner();
        ra = turn * ra;
        ta = turn * ta + Vector3::new(delta[3], delta[4], delta[5]);
        log_scale += Vector3::new(delta[6], delta[7], delta[8]);
        // A taper past ±1 would turn the prior's bottom or rim inside out.
        tau = (tau + delta[9]).clamp(-MAX_TAPER, MAX_TAPER);
        if cfg.estimate_scale {
            // The walk and the next rebuild of the tree need the model at the new scale.
            scaled = size.component_mul(&log_scale.map(f64::exp));
            for (m, p) in model.iter_mut().zip(&prior.points) {
                *m = shaped(p, &scaled, tau);
            }
        }
        kernel = (kernel * cfg.kernel_decay).max(cfg.kernel_min_m);
    }
    // o = R q + t and model ≈ ra q + ta, so the model's axes are R raᵀ in the camera frame.
    // The object's centre, at the model's origin, is q = −raᵀ ta.
    let out = rotation * ra.transpose();
    let centre = translation - out * ta;
    let angle = Rotation3::from_matrix_unchecked(ra).angle().to_degrees();
    let n = q.len() as f64;
    (out.iter().chain(centre.iter()).all(|v| v.is_finite()) && angle <= cfg.max_turn_deg).then_some(Alignment {
        rotation: out,
        turn_deg: angle,
        shift_m: ta.norm(),
        translation: centre,
        inliers_before: inliers_before as f64 / n,
        inliers_after: inliers_after as f64 / n,
        cost: last_cost / n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every number a pass sums, as bits.
    fn bits(s: &Sums) -> Vec<u64> {
        let mut v: Vec<f64> = s.h.iter().chain(s.g.iter()).chain(s.plane.iter().flatten()).copied().collect();
        v.extend([s.sw, s.cost]);
        v.extend(s.swp.iter().chain(s.swpp.iter()));
        v.into_iter().map(f64::to_bits).chain([s.near as u64]).collect()
    }

    #[test]
    fn every_cpu_level_sums_the_same_bits() {
        let prior = AlignPrior::new(&shape());
        let size = Vector3::new(0.1, 0.12, 0.1);
        let model: Vec<Vector3<f64>> = prior.points.iter().map(|p| p.component_mul(&size)).collect();
        let coords: Vec<[f64; 3]> = model.iter().map(|m| [m.x, m.y, m.z]).collect();
        let tree = ImmutableKdTree::new_from_slice(&coords).unwrap();
        let ra = Rotation3::from_euler_angles(0.1, -0.2, 0.3).into_inner();
        let ta = Vector3::new(0.004, -0.002, 0.003);
        let q: Vec<Vector3<f64>> = model.iter().step_by(3).map(|m| m * 1.03 + Vector3::new(0.001, 0.0, -0.002)).collect();
        for exact in [true, false] {
            let pass = Pass {
                ra: &ra,
                ta: &ta,
                model: &model,
                normals: &prior.normals,
                seen_index: &[],
                seen: None,
                tree: &tree,
                exact,
                k2: 1e-4,
                pp: 0.5,
                near2: 1e-4,
                tally: true,
                scale: true,
                taper: Some(size),
            };
            let start: Vec<usize> = (0..q.len()).map(|i| (i * 7) % model.len()).collect();
            let mut portable_matches = start.clone();
            let portable = pass.sums_in(&prior, &q, &mut portable_matches);
            assert!(portable.sw > 0.0 && portable.near > 0, "a pass that sums something");
            #[cfg(target_arch = "x86_64")]
            for mode in [CpuMode::Avx2, CpuMode::Avx512] {
                if !mode.is_supported() {
                    continue;
                }
                let mut matches = start.clone();
                // SAFETY: the CPU supports the mode's instructions (checked above).
                let wide = unsafe {
                    if mode == CpuMode::Avx2 {
                        pass.sums_avx2(&prior, &q, &mut matches)
                    } else {
                        pass.sums_avx512(&prior, &q, &mut matches)
                    }
                };
                assert_eq!(matches, portable_matches, "{mode}, exact {exact}");
                assert_eq!(bits(&wide), bits(&portable), "{mode}, exact {exact}");
            }
        }
    }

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

    /// The points of `unit` at `size`, posed by `rotation` and `t`, that a REAL275 camera
    /// sees: the synthetic renderer's z-buffer, without sensor noise.
    fn seen(unit: &[Vector3<f32>], rotation: &Matrix3<f64>, size: &Vector3<f64>, t: &Vector3<f64>) -> Vec<Point3<f32>> {
        use crate::geometry::Camera;
        use crate::synth::render::{self, Placed};
        let surfels = surface::Surfels::from_points(unit.iter().map(|p| p.component_mul(&size.cast())).collect());
        let placed = Placed { surfels: &surfels, rotation: *rotation, translation: *t };
        let camera = Camera::REAL275;
        let viewport = render::object_viewport(&camera, &placed, 1.0).expect("the object is in view");
        let r = render::render(&camera, viewport, None, &[placed], 1.0, f64::INFINITY);
        let w = viewport.width as usize;
        r.label
            .iter()
            .zip(&r.depth)
            .enumerate()
            .filter(|(_, (l, z))| **l != render::LABEL_NONE && z.is_finite())
            .map(|(i, (_, z))| crate::synth::scene::back_project(&camera, viewport.x0 as usize + i % w, viewport.y0 as usize + i / w, *z))
            .collect()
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
        let observed = seen(&unit, &truth, &size, &t);
        // The estimate: 9° off about the axis, its centre 5 mm off.
        let start = turn(Vector3::y(), 9.0) * truth;
        let fit = aligned_rotation(&AlignConfig::default(), &prior, &observed, &start, &(t + Vector3::new(0.005, 0.0, 0.0)), &size)
            .expect("a fit");
        let err = Rotation3::from_matrix_unchecked(fit.rotation.transpose() * truth).angle().to_degrees();
        assert!(err < 1.5, "{err}° from the truth (started 9° off)");
        let off = (fit.translation - t).norm();
        assert!(off < 2e-3, "the fitted centre is {off} m from the truth (started 5 mm off)");
    }

    #[test]
    fn a_mug_turned_far_about_its_axis_is_found_by_the_twist_search_and_a_right_one_is_kept() {
        let unit = shape();
        let prior = AlignPrior::new(&unit);
        let cfg = AlignConfig::of_category(Category::Mug);
        let size = Vector3::new(0.12, 0.1, 0.12);
        let truth = turn(Vector3::new(0.1, 1.0, 0.2), 20.0);
        let t = Vector3::new(0.03, 0.02, 0.75);
        let observed = seen(&unit, &truth, &size, &t);
        let err = |r: &Matrix3<f64>| Rotation3::from_matrix_unchecked(r.transpose() * truth).angle().to_degrees();
        // 130° off about the axis: the plain fit stays on the body's plateau.
        let wrong = truth * turn(Vector3::y(), 130.0);
        let plain = aligned_rotation(&cfg, &prior, &observed, &wrong, &t, &size);
        let (k, alt) = twist_alternative(&cfg, &prior, &observed, &wrong, &t, &size).expect("a start fits");
        assert!(err(&alt.rotation) < 5.0, "the search ends {}° off", err(&alt.rotation));
        let (kept_k, kept) = chosen_fit(plain, Some((k, alt)), 0.015).expect("a fit");
        assert!(err(&kept.rotation) < 5.0 && kept_k == k && k > 0, "the search's fit wins: {}° off", err(&kept.rotation));
        assert!(plain.is_none_or(|p| err(&p.rotation) > 20.0 && p.cost > alt.cost + 0.015), "the plain fit found the handle itself");
        // 6° off: the plain fit is right, and no other start undercuts it by the margin.
        let near = truth * turn(Vector3::y(), 6.0);
        let plain = aligned_rotation(&cfg, &prior, &observed, &near, &t, &size).expect("a fit");
        let alternative = twist_alternative(&cfg, &prior, &observed, &near, &t, &size);
        let (kept_k, kept) = chosen_fit(Some(plain), alternative, 0.015).expect("a fit");
        assert_eq!(twist_start(&near, kept_k), near, "the plain fit is kept");
        assert!(err(&kept.rotation) < 2.0, "{}°", err(&kept.rotation));
    }

    #[test]
    fn an_instance_of_another_size_than_the_estimate_is_still_turned_right() {
        let unit = shape();
        let prior = AlignPrior::new(&unit);
        let size = Vector3::new(0.12, 0.1, 0.12);
        // The object is 25 % taller and 15 % slimmer than the network's size says.
        let true_size = size.component_mul(&Vector3::new(0.85, 1.25, 0.85));
        let truth = turn(Vector3::new(0.3, 1.0, -0.2), 40.0);
        let t = Vector3::new(-0.04, 0.03, 0.7);
        let observed = seen(&unit, &truth, &true_size, &t);
        let start = turn(Vector3::new(0.1, 1.0, 0.0), 10.0) * truth;
        let error = |cfg: &AlignConfig| {
            let r = aligned_rotation(cfg, &prior, &observed, &start, &t, &size).expect("a fit").rotation;
            Rotation3::from_matrix_unchecked(r.transpose() * truth).angle().to_degrees()
        };
        let scaled = error(&AlignConfig::default());
        let rigid = error(&AlignConfig { estimate_scale: false, ..AlignConfig::default() });
        assert!(scaled < 3.0, "{scaled}° from the truth with the scale fitted (started 10° off)");
        assert!(rigid > 2.0 * scaled, "held at the wrong size the fit is {rigid}° off, fitting the scale {scaled}°");
    }

    #[test]
    fn a_body_that_widens_to_its_rim_is_not_tilted_when_the_taper_is_fitted() {
        // The instance's body widens by 40 % from bottom to rim (a flower-pot mug); the
        // prior is straight. Seen from one side, the straight prior leans its axis
        // towards the visible wall; fitting the taper keeps it upright.
        let unit = shape();
        let tapered: Vec<Vector3<f32>> =
            unit.iter().map(|p| if p.x <= 0.3 { Vector3::new(p.x * (1.0 + 0.4 * p.y), p.y, p.z * (1.0 + 0.4 * p.y)) } else { *p }).collect();
        let prior = AlignPrior::new(&unit);
        let size = Vector3::new(0.12, 0.1, 0.12);
        let truth = turn(Vector3::new(0.1, 1.0, 0.3), 35.0);
        let t = Vector3::new(0.03, 0.02, 0.7);
        let observed = seen(&tapered, &truth, &size, &t);
        let start = turn(Vector3::new(1.0, 0.2, 0.0), 4.0) * turn(Vector3::y(), 8.0) * truth;
        let tilt = |cfg: &AlignConfig| {
            let r = aligned_rotation(cfg, &prior, &observed, &start, &t, &size).expect("a fit").rotation;
            ((r * Vector3::y()).dot(&(truth * Vector3::y()))).clamp(-1.0, 1.0).acos().to_degrees()
        };
        let mug = AlignConfig::of_category(Category::Mug);
        let straight = tilt(&AlignConfig { taper: false, ..mug });
        let fitted = tilt(&mug);
        // 9.3° straight, 0.3° with the taper here.
        assert!(fitted < 1.5, "the axis is {fitted}° off with the taper fitted (started 4° off)");
        assert!(straight > 3.0 * fitted, "without the taper the axis is {straight}° off, with it {fitted}°");
    }

    #[test]
    fn of_several_shapes_the_one_the_points_come_from_is_kept() {
        // The instance: an oval body with the handle, the prior a round one. Both are
        // candidates; the fit keeps the instance's, and the round prior fits it worse.
        let oval: Vec<Vector3<f32>> = shape().iter().map(|p| if p.x <= 0.3 { Vector3::new(p.x, p.y, p.z * 0.6) } else { *p }).collect();
        let (round, instance) = (AlignPrior::new(&shape()), AlignPrior::new(&oval));
        let size = Vector3::new(0.12, 0.1, 0.12);
        let truth = turn(Vector3::new(-0.2, 1.0, 0.3), 25.0);
        let t = Vector3::new(0.02, 0.01, 0.75);
        let observed = seen(&oval, &truth, &size, &t);
        let start = turn(Vector3::new(0.0, 1.0, 0.2), 8.0) * truth;
        let cfg = AlignConfig::default();
        let (k, best) = aligned_rotation_among(&cfg, &[&round, &instance], 0.0, &observed, &start, &t, &size).expect("a fit");
        let alone = aligned_rotation(&cfg, &round, &observed, &start, &t, &size).expect("a fit");
        assert_eq!(k, 1, "the instance's shape explains its points best: {best:?} against the prior's {alone:?}");
        assert!(best.cost < alone.cost, "{} against {}", best.cost, alone.cost);
        let err = Rotation3::from_matrix_unchecked(best.rotation.transpose() * truth).angle().to_degrees();
        assert!(err < 1.5, "{err}° from the truth (started 8° off)");
        assert_eq!(best_fit([(0, None), (1, None)]), None);
        // A margin larger than the shape's lead keeps the prior.
        let lead = alone.cost - best.cost;
        let (k, _) = aligned_rotation_among(&cfg, &[&round, &instance], lead + 1e-6, &observed, &start, &t, &size).expect("a fit");
        assert_eq!(k, 0);
        assert_eq!(chosen_fit(None, Some((2, best)), 1.0), Some((2, best)));
        assert_eq!(chosen_fit(Some(alone), None, 0.0), Some((0, alone)));
    }

    #[test]
    fn the_camera_sees_the_near_wall_and_not_the_far_one() {
        // The test shape's shell (radius 0.3 of a 0.12 m box) seen from 0.7 m along -z:
        // the wall facing the camera is seen, the wall behind it is not.
        let size = Vector3::new(0.12, 0.1, 0.12);
        let model: Vec<Vector3<f64>> = shape().iter().map(|p| p.cast::<f64>().component_mul(&size)).collect();
        let eye = Vector3::new(0.0, 0.0, -0.7);
        let seen = visible_from(&model, &eye);
        let (mut near, mut far) = ((0, 0), (0, 0));
        for (m, s) in model.iter().zip(&seen) {
            let bucket = if m.z < -0.02 { &mut near } else if m.z > 0.02 { &mut far } else { continue };
            bucket.0 += usize::from(*s);
            bucket.1 += 1;
        }
        assert_eq!(near.0, near.1, "near wall: {near:?}");
        assert_eq!(far.0, 0, "far wall: {far:?}");
        // From inside the shape, or with nothing to see, every point is matched.
        assert!(visible_from(&model, &Vector3::zeros()).iter().all(|s| *s));
        assert!(visible_from(&model, &Vector3::new(f64::NAN, 0.0, 0.0)).iter().all(|s| *s));
        assert!(visible_from(&model[..5], &eye).iter().all(|s| *s));
    }

    #[test]
    fn unusable_input_gives_no_rotation() {
        let prior = AlignPrior::new(&shape());
        let cfg = AlignConfig::default();
        let (r, t, s) = (Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0), Vector3::repeat(0.1));
        assert!(aligned_rotation(&cfg, &prior, &[], &r, &t, &s).is_none());
        let nan = vec![Point3::new(f32::NAN, 0.0, 1.0); 300];
        assert!(aligned_rotation(&cfg, &prior, &nan, &r, &t, &s).is_none());
        let far = vec![Point3::new(0.0, 0.0, 3.0f32); 300];
        assert!(aligned_rotation(&cfg, &prior, &far, &r, &t, &s).is_none(), "no point in the ball");
        let same = vec![Point3::new(0.0, 0.0, 1.0f32); 300];
        if let Some(Alignment { rotation: r, .. }) = aligned_rotation(&cfg, &prior, &same, &r, &t, &s) {
            assert!(r.iter().all(|v| v.is_finite()));
        }
        let huge = vec![Point3::new(1e30f32, -1e30, 1.0); 300];
        let big = Vector3::repeat(1e31);
        for (cloud, t, s) in [(&huge, Vector3::new(1e30, -1e30, 1.0), big), (&same, t, Vector3::repeat(f64::MAX / 4.0))] {
            if let Some(Alignment { rotation: r, .. }) = aligned_rotation(&cfg, &prior, cloud, &r, &t, &s) {
                assert!(r.iter().all(|v| v.is_finite()), "extreme coordinates give a finite rotation or none");
            }
        }
        let pts: Vec<Point3<f32>> = shape().iter().map(|p| Point3::from(p * 0.1 + Vector3::new(0.0, 0.0, 1.0))).collect();
        assert!(aligned_rotation(&cfg, &prior, &pts, &r, &t, &Vector3::new(0.1, 0.0, 0.1)).is_none(), "zero size");
    }
}
