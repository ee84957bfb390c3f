//! The GeoReF refiner: input checks, sampling, then N batched network steps.

use super::align::{self, aligned_rotation, applied_rotation, best_fit, chosen_among, chosen_fit, AlignConfig, AlignPrior, Alignment};
use super::fit::fit;
use super::gains::{Gain, StepGains};
use super::sampling::ball_sample;
use super::update::{rot6d_to_matrix, sanitize_rotation, size_is_valid, update_translation};
use super::{Detection, PoseRefiner, RefineError, RefineOptions, Refinement};
use crate::geometry::{Camera, Category, PoseEstimate};
use crate::model::{Config, DenseFeatures, GeoRef, HeadOutputs};
use crate::priors::{PriorError, Priors, ShapeError};
use crate::status::StatusCode;
use candle_core::{DType, Device, Tensor};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, RwLock};

/// One detection's network input, already sampled: what the parity fixture records.
#[derive(Debug, Clone)]
pub struct SampledInput {
    /// Carried into errors.
    pub id: String,
    /// N observed points, camera frame (metres).
    pub observed: Vec<Vector3<f32>>,
    /// N prior points, unit box per axis (object frame).
    pub prior: Vec<Vector3<f32>>,
    /// The initial estimate (checked, and its rotation re-orthonormalized, first).
    pub initial: PoseEstimate,
    /// Focal lengths (pixels) of the camera the points were measured with.
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
}

/// One step's raw head outputs for one detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadStep {
    /// The rot6d vectors (a, b).
    pub rot6d: [f32; 6],
    /// The image-space translation update (vx, vy, vz).
    pub dt: [f32; 3],
    /// The size update (metres).
    pub ds: [f32; 3],
}

/// The result of [`GeoRefRefiner::refine_sampled`] for one detection.
#[derive(Debug, Clone)]
pub struct SampledTrajectory {
    /// `poses[0]` is the sanitized initial estimate, `poses[i]` the estimate after step i.
    pub poses: Vec<PoseEstimate>,
    /// `heads[i]` are the raw outputs of step i + 1.
    pub heads: Vec<HeadStep>,
}

/// Loads GeoReF weights with the `<stem>.json` config beside them (the paper's widths
/// without one) and the step gains beside them (`<stem>.steps.json`; gains of 1 without
/// one): what replay, bench, calibrate and the node all load.
pub fn load_network(weights: &Path, device: &Device) -> Result<(GeoRef, StepGains), String> {
    let cfg = Config::load_beside(weights).map_err(|e| format!("model config for {}: {e}", weights.display()))?;
    let gains = StepGains::load_beside(weights).map_err(|e| format!("step gains for {}: {e}", weights.display()))?;
    let model = GeoRef::load(&cfg, weights, device).map_err(|e| format!("cannot load model {}: {e:#}", weights.display()))?;
    Ok((model, gains))
}

/// GeoReF around a loaded network and the category priors.
pub struct GeoRefRefiner {
    model: GeoRef,
    /// Behind a lock so that a running node can swap a prior through a shared refiner.
    priors: RwLock<Priors>,
    /// The shapes the final alignment fits, estimated on first use, by category and
    /// whether its instance shapes are fitted too: the prior first, then those.
    align_priors: RwLock<BTreeMap<(Category, bool), Arc<Vec<AlignPrior>>>>,
    gains: StepGains,
    device: Device,
}

impl GeoRefRefiner {
    /// A refiner running `model` (whose tensors live on `device`) with `priors`, applying
    /// every step's whole update (the paper's loop).
    pub fn new(model: GeoRef, priors: Priors, device: Device) -> GeoRefRefiner {
        GeoRefRefiner { model, priors: RwLock::new(priors), align_priors: RwLock::default(), gains: StepGains::paper(), device }
    }

    /// The same refiner applying `gains` of each step's update ([`super::gains`]).
    pub fn with_step_gains(self, gains: StepGains) -> GeoRefRefiner {
        GeoRefRefiner { gains, ..self }
    }

    /// Replaces the step gains; takes effect from the next `refine_batch` call.
    pub fn set_step_gains(&mut self, gains: StepGains) {
        self.gains = gains;
    }

    /// The step gains in use.
    pub fn step_gains(&self) -> &StepGains {
        &self.gains
    }

    /// The network.
    pub fn model(&self) -> &GeoRef {
        &self.model
    }

    /// A copy of the priors in use.
    pub fn priors(&self) -> Priors {
        self.read_priors().clone()
    }

    /// Replaces the prior of `category` from a PLY file; on error the old one is kept.
    /// Takes effect from the next `refine_batch` call.
    pub fn set_prior(&self, category: Category, path: &Path) -> Result<(), PriorError> {
        // A prior file is a few kB: reading it under the lock stalls refinement briefly.
        let mut priors = self.priors.write().unwrap_or_else(|poisoned| poisoned.into_inner());
        priors.set(category, path)?;
        self.align_priors.write().unwrap_or_else(|poisoned| poisoned.into_inner()).retain(|(c, _), _| *c != category);
        Ok(())
    }

    /// Replaces every category's instance shapes with those of `<dir>/shapes.json`; on
    /// error the old ones are kept. Takes effect from the next `refine_batch` call.
    pub fn set_shapes(&self, dir: &Path) -> Result<(), ShapeError> {
        let mut priors = self.priors.write().unwrap_or_else(|poisoned| poisoned.into_inner());
        priors.load_shapes(dir)?;
        self.align_priors.write().unwrap_or_else(|poisoned| poisoned.into_inner()).clear();
        Ok(())
    }

    /// The alignment's view of `category`'s prior, and of its instance shapes when the
    /// gains fit them (`None` without a prior).
    fn align_shapes(&self, category: Category) -> Option<Arc<Vec<AlignPrior>>> {
        let key = (category, self.gains.align_shapes.contains_key(&category));
        if let Some(p) = self.align_priors.read().unwrap_or_else(|poisoned| poisoned.into_inner()).get(&key) {
            return Some(p.clone());
        }
        let shapes = Arc::new(AlignPrior::of_category(&self.read_priors(), key.0, key.1)?);
        self.align_priors.write().unwrap_or_else(|poisoned| poisoned.into_inner()).insert(key, shapes.clone());
        Some(shapes)
    }

    /// Turns each trajectory's last rotation by its category's share of the final
    /// alignment's turn ([`super::align`]), fitted to the category's prior and, where the
    /// gains say so, to each of its instance shapes, keeping the best fit, and moves its
    /// translation by the category's share of the fitted centre's shift; detections of
    /// other categories, or whose points give no fit, keep the network's pose. Where the
    /// gains name a twist margin, the prior's fit also searches the turn about the
    /// object's axis ([`super::align::twist_alternative`]).
    fn align_last(&self, trajectories: &mut [Result<SampledTrajectory, RefineError>], clouds: &[&[Point3<f32>]], categories: &[Option<Category>]) {
        let jobs: Vec<(usize, Category, f64, Arc<Vec<AlignPrior>>)> = categories
            .iter()
            .enumerate()
            .filter_map(|(i, c)| {
                let c = (*c)?;
                let share = self.gains.align(c);
                (share > 0.0 && trajectories[i].is_ok()).then_some(())?;
                Some((i, c, share, self.align_shapes(c)?))
            })
            .collect();
        // Each job's pose after the last step, which every fit starts from.
        let lasts: Vec<Option<PoseEstimate>> =
            jobs.iter().map(|(i, _, _, _)| trajectories[*i].as_ref().ok().and_then(|t| t.poses.last().copied())).collect();
        let twisted = |j: usize| self.gains.align_twist.contains_key(&jobs[j].1);
        // One task per fit: a frame's few detections would leave a worker idle. The
        // longest first, each its own task: a mug's fit is three times any other's, and
        // split in halves by index the tasks left one worker waiting for it. A twist
        // search's short screening fits (`Fit::Screen`) run first, so that the full fit of
        // the start they pick shares the workers with every other full fit.
        #[derive(Clone, Copy)]
        enum Fit {
            Shape(usize),
            Screen(usize),
            Twist(usize),
        }
        let cfg_of = |j: usize, fit: Fit| {
            let full = AlignConfig::of_category(jobs[j].1);
            if matches!(fit, Fit::Screen(_)) { align::twist_screen(&full) } else { full }
        };
        let run = |tasks: Vec<(usize, Fit)>| -> Vec<(usize, Fit, Option<Alignment>)> {
            let mut tasks = tasks;
            tasks.sort_by_key(|&(j, fit)| std::cmp::Reverse(cfg_of(j, fit).work()));
            tasks
                .into_par_iter()
                .with_max_len(1)
                .map(|(j, fit)| {
                    let (i, _, _, shapes) = &jobs[j];
                    let a = lasts[j].and_then(|last| {
                        let (k, rotation) = match fit {
                            Fit::Shape(k) => (k, last.rotation),
                            Fit::Screen(t) | Fit::Twist(t) => (0, align::twist_start(&last.rotation, t)),
                        };
                        aligned_rotation(&cfg_of(j, fit), &shapes[k], clouds[*i], &rotation, &last.translation, &last.size)
                    });
                    (j, fit, a)
                })
                .collect()
        };
        let screens = run(
            (0..jobs.len()).filter(|&j| twisted(j)).flat_map(|j| (1..align::TWIST_STARTS).map(move |t| (j, Fit::Screen(t)))).collect(),
        );
        // Each search's cheapest screened start (as `align::twist_alternative` picks it),
        // fitted in full beside the shapes' fits.
        let picks = (0..jobs.len()).filter_map(|j| {
            let screened = screens.iter().filter_map(|(jj, fit, a)| match fit {
                Fit::Screen(t) if *jj == j => Some((*t, *a)),
                _ => None,
            });
            best_fit(screened).map(|(t, _)| (j, Fit::Twist(t)))
        });
        let fits = run(
            jobs.iter().enumerate().flat_map(|(j, (_, _, _, shapes))| (0..shapes.len()).map(move |k| (j, Fit::Shape(k)))).chain(picks).collect(),
        );
        for (j, (i, category, share, _)) in jobs.iter().enumerate() {
            let Some(last) = lasts[j] else { continue };
            let mine: Vec<(usize, Option<Alignment>)> =
                fits.iter().filter_map(|(jj, fit, a)| match fit { Fit::Shape(k) if *jj == j => Some((*k, *a)), _ => None }).collect();
            let margin = self.gains.align_shapes.get(category).copied().unwrap_or(0.0);
            let Some((k, a)) = chosen_among(&mine, margin) else { continue };
            // The twist search competes with the prior's fit only: a shape that won had
            // already explained the points better than the prior.
            let (from, a) = match (k, self.gains.align_twist.get(category)) {
                (0, Some(twist_margin)) => {
                    let alternative = fits.iter().find_map(|(jj, fit, a)| match (fit, a) {
                        (Fit::Twist(t), Some(a)) if *jj == j => Some((*t, *a)),
                        _ => None,
                    });
                    let (t, a) = chosen_fit(Some(a), alternative, *twist_margin).unwrap_or((0, a));
                    (align::twist_start(&last.rotation, t), a)
                }
                _ => (last.rotation, a),
            };
            if let Ok(traj) = &mut trajectories[*i] {
                if let Some(last) = traj.poses.last_mut() {
                    last.rotation = applied_rotation(*category, &from, &a.rotation, *share);
                    last.translation += (a.translation - last.translation) * self.gains.align_centre(*category);
                }
            }
        }
    }

    /// Grows each trajectory's last box to hold its observed points ([`super::extent`]),
    /// for the categories the gains name; the others keep their box.
    fn contain_last(&self, trajectories: &mut [Result<SampledTrajectory, RefineError>], clouds: &[&[Point3<f32>]], categories: &[Option<Category>]) {
        for ((traj, cloud), category) in trajectories.iter_mut().zip(clouds).zip(categories) {
            let (Ok(traj), Some(extent)) = (traj, category.and_then(|c| self.gains.extent.get(&c))) else { continue };
            if let Some(last) = traj.poses.last_mut() {
                *last = extent.contain(cloud, last);
            }
        }
    }

    fn read_priors(&self) -> std::sync::RwLockReadGuard<'_, Priors> {
        // `Priors::set` changes the map only after the file checked out, so a panic
        // while the lock was held cannot leave a half-written prior: poison is harmless.
        self.priors.read().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Points per cloud the network takes (observed and prior alike).
    pub fn num_points(&self) -> usize {
        self.model.config().num_points()
    }

    /// Checks one detection and samples its network input (per-detection seed `seed`).
    fn prepare(&self, camera: &Camera, det: &Detection, seed: u64) -> Result<(Category, SampledInput, usize), RefineError> {
        let fail = |code, reason: String| RefineError { id: det.id.clone(), code, reason };
        let category: Category = det.class.parse().map_err(|e: crate::geometry::category::UnknownCategory| {
            fail(StatusCode::UnknownClass, e.to_string())
        })?;
        let n = self.num_points();
        let priors = self.read_priors();
        let prior = priors
            .get(category)
            .ok_or_else(|| fail(StatusCode::UnknownClass, format!("no prior is loaded for {category}")))?;
        if prior.len() < n {
            return Err(fail(
                StatusCode::UnknownClass,
                format!("the prior for {category} has {} points; the network needs {n}", prior.len()),
            ));
        }
        let initial = sanitize_estimate(&det.initial).map_err(|(code, reason)| fail(code, reason))?;
        check_focal(camera.fx, camera.fy).map_err(|reason| fail(StatusCode::NoCameraInfo, reason))?;
        let finite: Vec<Point3<f32>> = det.points.iter().copied().filter(|p| p.iter().all(|c| c.is_finite())).collect();
        let dropped = det.points.len() - finite.len();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sample = ball_sample(&finite, &initial.translation, &initial.size, n, &mut rng).ok_or_else(|| {
            let reason = if det.points.is_empty() {
                "the object cloud is empty".to_string()
            } else {
                format!("all {} points of the object cloud are non-finite", det.points.len())
            };
            fail(StatusCode::EmptyCloud, reason)
        })?;
        let input = SampledInput {
            id: det.id.clone(),
            observed: sample.points,
            prior: prior[..n].to_vec(),
            initial,
            fx: camera.fx,
            fy: camera.fy,
        };
        Ok((category, input, dropped))
    }

    /// Runs `iterations` steps of the paper's loop (every gain 1) on already-sampled
    /// inputs, all detections in one network call per step. A detection whose input is
    /// unusable, or whose estimate becomes degenerate, fails alone; the others go on.
    pub fn refine_sampled(&self, inputs: &[SampledInput], iterations: usize) -> Vec<Result<SampledTrajectory, RefineError>> {
        self.run_steps(inputs, iterations, 1, &vec![None; inputs.len()])
    }

    /// [`Self::refine_sampled`] with the step gains of each input's category (`None`:
    /// gains of 1), its steps numbered from `first_step`.
    fn run_steps(
        &self,
        inputs: &[SampledInput],
        iterations: usize,
        first_step: usize,
        categories: &[Option<Category>],
    ) -> Vec<Result<SampledTrajectory, RefineError>> {
        let n = self.num_points();
        let mut states: Vec<Result<SampledTrajectory, RefineError>> = inputs
            .iter()
            .map(|inp| {
                let fail = |code, reason: String| RefineError { id: inp.id.clone(), code, reason };
                if inp.observed.len() != n || inp.prior.len() != n {
                    let code = if inp.observed.is_empty() { StatusCode::EmptyCloud } else { StatusCode::Internal };
                    return Err(fail(
                        code,
                        format!("expected {n} observed and {n} prior points, got {} and {}", inp.observed.len(), inp.prior.len()),
                    ));
                }
                let finite = |v: &Vec<Vector3<f32>>| v.iter().all(|p| p.iter().all(|c| c.is_finite()));
                if !finite(&inp.observed) || !finite(&inp.prior) {
                    return Err(fail(StatusCode::Internal, "the sampled points are not all finite".into()));
                }
                check_focal(inp.fx, inp.fy).map_err(|reason| fail(StatusCode::NoCameraInfo, reason))?;
                let initial = sanitize_estimate(&inp.initial).map_err(|(code, reason)| fail(code, reason))?;
                Ok(SampledTrajectory { poses: vec![initial], heads: Vec::new() })
            })
            .collect();

        for step in 1..=iterations {
            let active: Vec<usize> = (0..inputs.len()).filter(|&i| states[i].is_ok()).collect();
            if active.is_empty() {
                break;
            }
            let outputs = match self.step(inputs, &states, &active) {
                Ok(o) => o,
                Err(e) => {
                    for &i in &active {
                        states[i] = Err(RefineError {
                            id: inputs[i].id.clone(),
                            code: StatusCode::Internal,
                            reason: format!("step {step}: the network failed: {e}"),
                        });
                    }
                    break;
                }
            };
            for (&i, head) in active.iter().zip(outputs) {
                let Ok(traj) = &mut states[i] else { continue };
                let current = *traj.poses.last().unwrap_or(&inputs[i].initial);
                let number = first_step.saturating_add(step - 1);
                let gain = categories.get(i).copied().flatten().map_or(Gain::ONE, |c| self.gains.at(c, number));
                match apply_step(&current, &head, &gain, inputs[i].fx, inputs[i].fy) {
                    Ok(next) => {
                        traj.poses.push(next);
                        traj.heads.push(head);
                    }
                    Err(reason) => {
                        states[i] = Err(RefineError {
                            id: inputs[i].id.clone(),
                            code: StatusCode::Internal,
                            reason: format!("step {step}: {reason}"),
                        })
                    }
                }
            }
        }
        states
    }

    /// One network call for the `active` detections at their current estimates.
    fn step(
        &self,
        inputs: &[SampledInput],
        states: &[Result<SampledTrajectory, RefineError>],
        active: &[usize],
    ) -> candle_core::Result<Vec<HeadStep>> {
        let at: Vec<(&SampledInput, PoseEstimate)> = active
            .iter()
            .filter_map(|&i| states[i].as_ref().ok().and_then(|t| t.poses.last()).map(|p| (&inputs[i], *p)))
            .collect();
        let (obs, prior, size) = self.focalize(&at)?;
        let out = self.model.forward(&obs, &prior, &size)?;
        head_steps(&out, at.len())
    }

    /// The network inputs of one step: `O − t0`, `R0 (s0 ⊙ p)` and `s0`, batched.
    fn focalize(&self, at: &[(&SampledInput, PoseEstimate)]) -> candle_core::Result<(Tensor, Tensor, Tensor)> {
        let n = self.num_points();
        let b = at.len();
        let mut obs: Vec<f32> = Vec::with_capacity(b * n * 3);
        let mut prior = Vec::with_capacity(b * n * 3);
        let mut size = Vec::with_capacity(b * 3);
        for (input, pose) in at {
            let t0 = pose.translation.cast::<f32>();
            for p in &input.observed {
                obs.extend((p - t0).iter());
            }
            for p in &input.prior {
                let k = pose.rotation * pose.size.component_mul(&p.cast::<f64>());
                prior.extend(k.iter().map(|&c| c as f32));
            }
            size.extend(pose.size.iter().map(|&c| c as f32));
        }
        Ok((
            Tensor::from_vec(obs, (b, n, 3), &self.device)?,
            Tensor::from_vec(prior, (b, n, 3), &self.device)?,
            Tensor::from_vec(size, (b, 3), &self.device)?,
        ))
    }

    /// The dense features and head outputs of step 1 for `inputs` (a debugging and
    /// parity aid; every input must be valid).
    pub fn first_step_features(&self, inputs: &[SampledInput]) -> Result<(Vec<HeadStep>, DenseFeatures), RefineError> {
        let mut at = Vec::with_capacity(inputs.len());
        for input in inputs {
            let initial = sanitize_estimate(&input.initial)
                .map_err(|(code, reason)| RefineError { id: input.id.clone(), code, reason })?;
            at.push((input, initial));
        }
        let internal = |e: candle_core::Error| RefineError {
            id: inputs.first().map(|i| i.id.clone()).unwrap_or_default(),
            code: StatusCode::Internal,
            reason: format!("the network failed: {e}"),
        };
        let (obs, prior, size) = self.focalize(&at).map_err(internal)?;
        let (out, feats) = self.model.forward_with_features(&obs, &prior, &size).map_err(internal)?;
        Ok((head_steps(&out, at.len()).map_err(internal)?, feats))
    }
}

/// The heads' outputs as per-detection arrays, checked to have batch `b`.
fn head_steps(out: &HeadOutputs, b: usize) -> candle_core::Result<Vec<HeadStep>> {
    let rows = |t: &Tensor, width: usize| -> candle_core::Result<Vec<Vec<f32>>> {
        let t = t.to_dtype(DType::F32)?;
        if t.dims() != [b, width] {
            candle_core::bail!("head output has shape {:?}, expected ({b}, {width})", t.dims());
        }
        t.to_vec2::<f32>()
    };
    let (r, t, s) = (rows(&out.rot6d, 6)?, rows(&out.dt, 3)?, rows(&out.ds, 3)?);
    Ok((0..b)
        .map(|j| HeadStep {
            rot6d: std::array::from_fn(|k| r[j][k]),
            dt: std::array::from_fn(|k| t[j][k]),
            ds: std::array::from_fn(|k| s[j][k]),
        })
        .collect())
}

/// The translation update divides by the focal lengths: they must be positive.
fn check_focal(fx: f64, fy: f64) -> Result<(), String> {
    if fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0 {
        Ok(())
    } else {
        Err(format!("unusable focal lengths fx = {fx}, fy = {fy}"))
    }
}

/// Checks an initial estimate, re-orthonormalizing a nearly orthonormal rotation.
fn sanitize_estimate(e: &PoseEstimate) -> Result<PoseEstimate, (StatusCode, String)> {
    let rotation = sanitize_rotation(&e.rotation).map_err(|r| (StatusCode::BadPose, r))?;
    if !e.translation.iter().all(|c| c.is_finite()) {
        return Err((StatusCode::BadPose, "the initial translation is not finite".into()));
    }
    if e.translation.z <= 0.0 {
        return Err((
            StatusCode::BadPose,
            format!("the initial translation has depth {} m (not in front of the camera)", e.translation.z),
        ));
    }
    if !size_is_valid(&e.size) {
        return Err((
            StatusCode::BadSize,
            format!("the initial size ({}, {}, {}) is not positive and finite", e.size.x, e.size.y, e.size.z),
        ));
    }
    Ok(PoseEstimate { rotation, translation: e.translation, size: e.size })
}

/// One pose update from the heads' outputs, `gain` of it applied; fails on a degenerate
/// or non-finite result.
fn apply_step(pose: &PoseEstimate, head: &HeadStep, gain: &Gain, fx: f64, fy: f64) -> Result<PoseEstimate, String> {
    let all_finite = head.rot6d.iter().chain(&head.dt).chain(&head.ds).all(|v| v.is_finite());
    if !all_finite {
        return Err(format!("the network output is not finite ({head:?})"));
    }
    let delta = rot6d_to_matrix(&head.rot6d.map(f64::from))?;
    let proposed = update_translation(&pose.translation, &head.dt.map(f64::from), fx, fy)?;
    let grown = pose.size + Vector3::from(head.ds.map(f64::from));
    // Gains in 0..=2 keep depth positive: a partial step lies between two positive depths,
    // and an extrapolated one is checked below.
    let (rotation, translation, size) = gain.apply(&pose.rotation, &pose.translation, &pose.size, &delta, &proposed, &grown);
    if translation.z <= 0.0 || !translation.iter().all(|c| c.is_finite()) {
        return Err(format!("the damped translation update puts the object at {translation:?}"));
    }
    if !size_is_valid(&size) {
        return Err(format!("the size update gives ({:.4}, {:.4}, {:.4}) m, not positive", size.x, size.y, size.z));
    }
    Ok(PoseEstimate { rotation, translation, size })
}

/// The sampling seed of the detection at `index` with `id`: a mix of all three, so
/// that a frame refined twice with the same seed gives the same result.
fn detection_seed(seed: u64, index: usize, id: &str) -> u64 {
    let fnv = id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3));
    splitmix64(splitmix64(seed ^ splitmix64(index as u64)) ^ fnv)
}

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl PoseRefiner for GeoRefRefiner {
    fn name(&self) -> &str {
        "georef"
    }

    fn refine_batch(
        &self,
        camera: &Camera,
        detections: &[Detection],
        options: &RefineOptions,
    ) -> Vec<Result<Refinement, RefineError>> {
        let mut inputs = Vec::with_capacity(detections.len());
        let mut clouds = Vec::with_capacity(detections.len());
        let prepared: Vec<Result<(Category, usize), RefineError>> = detections
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let (category, input, dropped) = self.prepare(camera, d, detection_seed(options.seed, i, &d.id))?;
                inputs.push(input);
                clouds.push(d.points.as_slice());
                Ok((category, dropped))
            })
            .collect();
        let categories: Vec<Option<Category>> = prepared.iter().filter_map(|p| p.as_ref().ok()).map(|(c, _)| Some(*c)).collect();
        let mut trajectories = self.run_steps(&inputs, options.iterations, options.first_step, &categories);
        // Only a detection's refinement is aligned: a tracked step starts from a seed aligned
        // at its detection and carried by the scene's motion, and aligning it again every
        // frame lost 5°2cm in README's tracking buckets (6-15: 82.3 → 76.5 on
        // bags/sequence.mcap).
        if options.iterations > 0 && options.first_step == 1 {
            self.align_last(&mut trajectories, &clouds, &categories);
            self.contain_last(&mut trajectories, &clouds, &categories);
        }
        let mut refined = trajectories.into_iter().zip(&inputs);
        let priors = self.read_priors();
        prepared
            .into_iter()
            .zip(detections)
            .map(|(p, det)| {
                let (category, dropped) = p?;
                let no_result = || RefineError { id: det.id.clone(), code: StatusCode::Internal, reason: "no result".into() };
                let (traj, input) = refined.next().ok_or_else(no_result)?;
                let traj = traj?;
                // The whole prior (not the network's first N points) gives the surface.
                let prior = priors.get(category).unwrap_or(&input.prior);
                Ok(Refinement {
                    id: det.id.clone(),
                    category,
                    fit: traj.poses.iter().map(|pose| fit(&input.observed, prior, pose)).collect(),
                    trajectory: traj.poses,
                    points_in: det.points.len(),
                    points_dropped: dropped,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detection_seeds_differ_by_seed_index_and_id() {
        let s = detection_seed(7, 0, "a");
        assert_eq!(s, detection_seed(7, 0, "a"));
        assert_ne!(s, detection_seed(8, 0, "a"));
        assert_ne!(s, detection_seed(7, 1, "a"));
        assert_ne!(s, detection_seed(7, 0, "b"));
    }
}
