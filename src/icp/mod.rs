//! The ICP baseline: the category prior, scaled by the initial size and posed at the
//! initial estimate, aligned to the observed points.
//!
//! A fair classic alternative to the learned refiner, fed the same way: the same
//! checks of the initial estimate, the same ball sampling of the observed points
//! ([`crate::refine::sampling::ball_sample`], the release's outlier handling) and the
//! same prior points. Each iteration matches every sampled observed point to its
//! nearest posed prior point (observed → model: the observation is a partial view
//! of the whole model, never the other way round) and takes one damped Gauss-Newton
//! step on point-to-plane residuals plus a small point-to-point term, under a
//! Geman-McClure kernel whose scale shrinks over the iterations (table and neighbour
//! points left in the ball stop pulling once the fit is close). The pose is rigid
//! plus, optionally, a per-axis scale regularized towards the initial size: a
//! partial view constrains the hidden extent poorly.
//!
//! The trajectory has one entry per "iteration group" of
//! [`IcpConfig::iterations_per_step`] ICP iterations, so a run of
//! `RefineOptions::iterations` groups is reported like the learned refiner's steps.

use crate::geometry::{Camera, Category, PoseEstimate};
use crate::priors::Priors;
use crate::refine::sampling::ball_sample;
use crate::refine::update::{sanitize_rotation, size_is_valid};
use crate::refine::{Detection, PoseRefiner, RefineError, RefineOptions, Refinement};
use crate::status::StatusCode;
use crate::synth::render::{self, Placed};
use crate::synth::surface::{self, Surfels};
use nalgebra::{Matrix3, Point3, Rotation3, SMatrix, SVector, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

/// The ICP's settings; the defaults were tuned on train-split scenes (docs/synth.md).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IcpConfig {
    /// Observed points drawn by the ball sampling (the learned refiner uses 512).
    pub points: usize,
    /// ICP iterations per reported step.
    pub iterations_per_step: usize,
    /// Estimate a per-axis scale as well as the rigid pose.
    pub estimate_scale: bool,
    /// Weight of the pull of log(size) towards log(initial size), per observed point,
    /// relative to |s0|² (the scale of the data terms' curvature).
    pub scale_prior: f64,
    /// The kernel scale (metres) of the first iteration, as a fraction of |s0|.
    pub kernel_start: f64,
    /// The smallest kernel scale (metres).
    pub kernel_min_m: f64,
    /// The kernel scale shrinks by this factor per iteration.
    pub kernel_decay: f64,
    /// Weight of the point-to-point residuals next to the point-to-plane one, at the
    /// first iteration; it falls linearly to `point_to_point_final` at the last.
    /// Point-to-point pulls hard from far away; point-to-plane is the precise end game
    /// (a rendered or measured surface lies between the prior's samples, not on them).
    pub point_to_point: f64,
    /// Weight of the point-to-point residuals at the last iteration.
    pub point_to_point_final: f64,
    /// Match observed points only to the prior points visible from the camera at the
    /// current estimate (a z-buffer of the posed prior's surfels, as projective ICP
    /// does): otherwise a thin wall's far side, or the back of the object, attracts
    /// the observed front.
    pub visibility: bool,
    /// Levenberg-Marquardt damping added to the normal equations' diagonal.
    pub damping: f64,
}

impl Default for IcpConfig {
    fn default() -> Self {
        IcpConfig {
            points: 512,
            iterations_per_step: 10,
            estimate_scale: true,
            scale_prior: 0.001,
            kernel_start: 0.3,
            kernel_min_m: 0.01,
            kernel_decay: 0.95,
            point_to_point: 1.0,
            point_to_point_final: 0.3,
            visibility: true,
            damping: 1e-6,
        }
    }
}

/// One category's prior: unit-box points and their normals.
#[derive(Debug, Clone)]
struct Prior {
    points: Vec<Vector3<f64>>,
    normals: Vec<Vector3<f64>>,
}

/// The ICP baseline as a [`PoseRefiner`] (`georef replay --method icp`).
#[derive(Debug, Clone)]
pub struct IcpRefiner {
    config: IcpConfig,
    priors: BTreeMap<Category, Prior>,
}

impl IcpRefiner {
    /// An ICP refiner over the given category priors.
    pub fn new(priors: &Priors, config: IcpConfig) -> IcpRefiner {
        let priors = priors
            .categories()
            .filter_map(|c| {
                let pts = priors.get(c)?;
                let s = surface::estimate(pts);
                Some((
                    c,
                    Prior {
                        points: pts.iter().map(|p| p.cast::<f64>()).collect(),
                        normals: s.normals.iter().map(|n| n.cast::<f64>()).collect(),
                    },
                ))
            })
            .collect();
        IcpRefiner { config, priors }
    }

    /// The settings.
    pub fn config(&self) -> &IcpConfig {
        &self.config
    }

    fn refine_one(
        &self,
        camera: &Camera,
        det: &Detection,
        options: &RefineOptions,
        seed: u64,
    ) -> Result<Refinement, RefineError> {
        let fail = |code, reason: String| RefineError { id: det.id.clone(), code, reason };
        let category: Category = det
            .class
            .parse()
            .map_err(|e: crate::geometry::category::UnknownCategory| fail(StatusCode::UnknownClass, e.to_string()))?;
        let prior = self
            .priors
            .get(&category)
            .ok_or_else(|| fail(StatusCode::UnknownClass, format!("no prior is loaded for {category}")))?;
        let rotation = sanitize_rotation(&det.initial.rotation).map_err(|r| fail(StatusCode::BadPose, r))?;
        let t0 = det.initial.translation;
        if !t0.iter().all(|c| c.is_finite()) || t0.z <= 0.0 {
            return Err(fail(
                StatusCode::BadPose,
                format!("the initial translation ({}, {}, {}) is not finite and in front of the camera", t0.x, t0.y, t0.z),
            ));
        }
        if !size_is_valid(&det.initial.size) {
            let s = det.initial.size;
            return Err(fail(
                StatusCode::BadSize,
                format!("the initial size ({}, {}, {}) is not positive and finite", s.x, s.y, s.z),
            ));
        }
        let initial = PoseEstimate { rotation, translation: t0, size: det.initial.size };
        let finite: Vec<Point3<f32>> = det.points.iter().copied().filter(|p| p.iter().all(|c| c.is_finite())).collect();
        let dropped = det.points.len() - finite.len();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sample = ball_sample(&finite, &initial.translation, &initial.size, self.config.points.max(1), &mut rng)
            .ok_or_else(|| {
                fail(StatusCode::EmptyCloud, format!("no finite point among the {} of the object cloud", det.points.len()))
            })?;
        let observed: Vec<Vector3<f64>> = sample.points.iter().map(|p| p.cast::<f64>()).collect();
        let mut state = State { rotation, translation: t0, log_size: initial.size.map(f64::ln) };
        let log_s0 = state.log_size;
        let mut kernel = (self.config.kernel_start * initial.size.norm()).max(self.config.kernel_min_m);
        let mut trajectory = vec![initial];
        if self.config.visibility
            && !(camera.fx.is_finite() && camera.fy.is_finite() && camera.fx > 0.0 && camera.fy > 0.0)
        {
            return Err(fail(
                StatusCode::NoCameraInfo,
                format!("unusable focal lengths fx = {}, fy = {}", camera.fx, camera.fy),
            ));
        }
        // The prior's discs at the initial size; later sizes only move the centres.
        let surfels = self.config.visibility.then(|| {
            Surfels::from_points(prior.points.iter().map(|p| p.component_mul(&initial.size).cast::<f32>()).collect())
        });
        let total = (options.iterations * self.config.iterations_per_step).max(2) as f64 - 1.0;
        let mut k = 0usize;
        for _ in 0..options.iterations {
            for _ in 0..self.config.iterations_per_step {
                let a = k as f64 / total;
                let pp = self.config.point_to_point * (1.0 - a) + self.config.point_to_point_final * a;
                let visible = surfels.as_ref().map(|s| visible_points(camera, s, prior, &state));
                let weights = Weights { kernel, point_to_point: pp };
                state = self.step(prior, &observed, visible.as_deref(), &state, &log_s0, weights);
                k += 1;
                kernel = (kernel * self.config.kernel_decay).max(self.config.kernel_min_m);
            }
            let pose = state.estimate();
            if !(pose.rotation.iter().chain(pose.translation.iter()).all(|v| v.is_finite()) && size_is_valid(&pose.size)) {
                return Err(fail(StatusCode::Internal, "ICP diverged to a non-finite estimate".into()));
            }
            trajectory.push(pose);
        }
        let prior_points: Vec<Vector3<f32>> = prior.points.iter().map(|p| p.cast()).collect();
        let fit = trajectory.iter().map(|pose| crate::refine::fit::fit(&sample.points, &prior_points, pose)).collect();
        Ok(Refinement { id: det.id.clone(), category, trajectory, fit, points_in: det.points.len(), points_dropped: dropped })
    }

    /// One ICP iteration: correspondences, robust weights, one damped Gauss-Newton step.
    fn step(
        &self,
        prior: &Prior,
        observed: &[Vector3<f64>],
        visible: Option<&[usize]>,
        st: &State,
        log_s0: &Vector3<f64>,
        weights: Weights,
    ) -> State {
        let Weights { kernel, point_to_point } = weights;
        let size = st.log_size.map(f64::exp);
        let r = st.rotation;
        let model: Vec<Vector3<f64>> = prior.points.iter().map(|p| r * p.component_mul(&size) + st.translation).collect();
        let normals: Vec<Vector3<f64>> = prior
            .normals
            .iter()
            .map(|n| (r * n.component_div(&size)).try_normalize(1e-12).unwrap_or_else(Vector3::z))
            .collect();
        let dof = if self.config.estimate_scale { 9 } else { 6 };
        let mut h = SMatrix::<f64, 9, 9>::zeros();
        let mut g = SVector::<f64, 9>::zeros();
        let k2 = kernel * kernel;
        let mut add = |jac: SVector<f64, 9>, res: f64, w: f64| {
            h += w * jac * jac.transpose();
            g += w * res * jac;
        };
        for o in observed {
            let (j, d2) = match visible {
                Some(idx) => nearest_among(&model, idx, o),
                None => nearest(&model, o),
            };
            let e = model[j] - o;
            // Geman-McClure weight of the point distance.
            let w = k2 * k2 / ((k2 + d2) * (k2 + d2));
            let arm = model[j] - st.translation;
            let sp = prior.points[j].component_mul(&size);
            let n = normals[j];
            let jac_row = |dir: &Vector3<f64>| {
                let rot = arm.cross(dir);
                let sc = (r.transpose() * dir).component_mul(&sp);
                SVector::<f64, 9>::from_iterator(rot.iter().chain(dir.iter()).chain(sc.iter()).copied())
            };
            add(jac_row(&n), n.dot(&e), w);
            if point_to_point > 0.0 {
                for axis in 0..3 {
                    let dir = Vector3::ith(axis, 1.0);
                    add(jac_row(&dir), e[axis], w * point_to_point);
                }
            }
        }
        let total_w = observed.len() as f64;
        for i in 0..9 {
            h[(i, i)] += self.config.damping * total_w;
        }
        if self.config.estimate_scale {
            let lam = self.config.scale_prior * total_w * log_s0.map(f64::exp).norm_squared();
            for a in 0..3 {
                h[(6 + a, 6 + a)] += lam;
                g[6 + a] += lam * (st.log_size[a] - log_s0[a]);
            }
        }
        let delta = if dof == 9 {
            h.cholesky().map(|c| -c.solve(&g))
        } else {
            let h6 = h.fixed_view::<6, 6>(0, 0).into_owned();
            let g6 = g.fixed_rows::<6>(0).into_owned();
            h6.cholesky().map(|c| {
                let d = -c.solve(&g6);
                SVector::<f64, 9>::from_iterator(d.iter().copied().chain([0.0; 3]))
            })
        };
        let Some(delta) = delta else { return st.clone() };
        let omega = Vector3::new(delta[0], delta[1], delta[2]);
        let dr = Rotation3::from_scaled_axis(omega);
        // The rotation acts about the current origin: model points move by ω × (m − t).
        State {
            rotation: dr.matrix() * r,
            translation: st.translation + Vector3::new(delta[3], delta[4], delta[5]),
            log_size: st.log_size + Vector3::new(delta[6], delta[7], delta[8]),
        }
    }
}

/// One iteration's place on the schedule.
#[derive(Debug, Clone, Copy)]
struct Weights {
    /// The Geman-McClure scale (metres).
    kernel: f64,
    /// The point-to-point residuals' weight.
    point_to_point: f64,
}

/// The estimate as ICP iterates on it.
#[derive(Debug, Clone)]
struct State {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    log_size: Vector3<f64>,
}

impl State {
    fn estimate(&self) -> PoseEstimate {
        PoseEstimate { rotation: self.rotation, translation: self.translation, size: self.log_size.map(f64::exp) }
    }
}

/// The nearest model point and its squared distance (brute force over the 1024 prior
/// points, which beats building a tree that changes every iteration).
fn nearest(model: &[Vector3<f64>], o: &Vector3<f64>) -> (usize, f64) {
    let mut best = (0, f64::INFINITY);
    for (j, m) in model.iter().enumerate() {
        let d = (m - o).norm_squared();
        if d < best.1 {
            best = (j, d);
        }
    }
    best
}

/// Fewer visible prior points than this (a degenerate or off-image estimate): match
/// against all of them.
const MIN_VISIBLE: usize = 20;

/// The prior points that win a pixel of the z-buffer at the current estimate.
fn visible_points(camera: &Camera, base: &Surfels, prior: &Prior, st: &State) -> Vec<usize> {
    let size = st.log_size.map(f64::exp);
    let moved = Surfels {
        points: prior.points.iter().map(|p| p.component_mul(&size).cast::<f32>()).collect(),
        ..base.clone()
    };
    let placed = Placed { surfels: &moved, rotation: st.rotation, translation: st.translation };
    let all = || (0..prior.points.len()).collect();
    let Some(viewport) = render::object_viewport(camera, &placed, 1.0) else { return all() };
    let r = render::render_front(camera, viewport, &[placed], 1.0);
    let mut seen = vec![false; prior.points.len()];
    for l in &r.label {
        if let Some((_, j)) = render::split_label(*l) {
            seen[j] = true;
        }
    }
    let idx: Vec<usize> = (0..seen.len()).filter(|&j| seen[j]).collect();
    if idx.len() < MIN_VISIBLE {
        all()
    } else {
        idx
    }
}

/// [`nearest`] among the model points listed in `idx` (not empty).
fn nearest_among(model: &[Vector3<f64>], idx: &[usize], o: &Vector3<f64>) -> (usize, f64) {
    let mut best = (idx[0], f64::INFINITY);
    for &j in idx {
        let d = (model[j] - o).norm_squared();
        if d < best.1 {
            best = (j, d);
        }
    }
    best
}

impl PoseRefiner for IcpRefiner {
    fn name(&self) -> &str {
        "icp"
    }

    fn refine_batch(
        &self,
        camera: &Camera,
        detections: &[Detection],
        options: &RefineOptions,
    ) -> Vec<Result<Refinement, RefineError>> {
        use rayon::prelude::*;
        detections
            .par_iter()
            .enumerate()
            .map(|(i, d)| self.refine_one(camera, d, options, detection_seed(options.seed, i, &d.id)))
            .collect()
    }
}

/// The sampling seed of the detection at `index` with `id`, mixed from all three so a
/// frame refined twice with the same seed samples the same points.
fn detection_seed(seed: u64, index: usize, id: &str) -> u64 {
    let fnv = id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3));
    let mix = |x: u64| {
        let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    mix(mix(seed ^ mix(index as u64)) ^ fnv)
}
