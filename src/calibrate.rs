//! Fitting the refiner's step gains ([`crate::refine::gains`]) on bags with ground truth,
//! then each category's share of the final alignment's turn and whether its alignment
//! fits the instance shapes too ([`fit_alignment`]), then whether and how its box is grown
//! to hold the observed points ([`fit_extent`]).
//!
//! Step by step, for each category: run the refiner with the gains already fitted for the
//! earlier steps, take every detection's estimate before the step and the network's full
//! update, and choose the gain in `0..=1` that minimises the mean error after the step,
//! separately for translation (cm), rotation (degrees; about the y axis only for the
//! symmetric categories and for mugs whose handle is hidden) and size (relative, summed
//! over the axes). Each error is truncated (at [`FitConfig`]'s caps) before the mean:
//! a detection whose initial pose is an outlier stays wrong whatever a step does, and its
//! size must not set the gain.
//!
//! Fit on bags of *training* instances (never the instances a benchmark scores), rendered
//! or recorded with settings of their own; detections and ground truth pair by stamp and
//! id, as `georef synth` writes them.

use crate::bag::{BagError, BagInput};
use crate::eval::{box_iou, rotation_error_deg};
use crate::frame::{parse_ground_truth, GroundTruthObject, Pairer, TOPIC_CAMERA_INFO, TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_OBJECT_CLOUDS};
use crate::geometry::{Camera, Category, PoseEstimate};
use crate::msgs::georef_msgs::ObjectCloudArray;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::vision_msgs::Detection3DArray;
use crate::priors::InstanceShape;
use crate::refine::align::{aligned_rotation, applied_rotation, best_fit, chosen_fit, twist_alternative, twist_start, AlignConfig, AlignPrior, Alignment};
use crate::refine::extent::Extent;
use crate::refine::gains::{Gain, StepGains};
use crate::refine::{Detection, GeoRefRefiner, PoseRefiner, RefineOptions};
use nalgebra::{Matrix3, Point3, Vector3};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// One frame's detections, each with its ground truth.
#[derive(Debug, Clone)]
pub struct TruthFrame {
    /// The frame's intrinsics.
    pub camera: Camera,
    /// Detections that have a ground-truth object of the same id.
    pub detections: Vec<Detection>,
    /// `truth[i]` belongs to `detections[i]`.
    pub truth: Vec<GroundTruthObject>,
}

/// What reading a bag for calibration found besides the frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TruthCount {
    /// Detections paired with a ground-truth object.
    pub paired: usize,
    /// Detections without one (or in a frame without camera_info).
    pub unpaired: usize,
}

/// Reads the frames of a bag (an MCAP file or a rosbag2 directory) whose detections have
/// ground truth of the same stamp and id. A damaged bag is refused: gains fitted on the
/// part before the damage would silently describe other data than the operator named.
pub fn frames_with_truth(path: &Path) -> Result<(Vec<TruthFrame>, TruthCount), CalibrateError> {
    let mut pairer = Pairer::new(64);
    let mut frames = Vec::new();
    let mut truth: HashMap<(i32, u32, String), GroundTruthObject> = HashMap::new();
    for msg in BagInput::open(path)?.messages() {
        let msg = msg.map_err(|d| CalibrateError::Damaged(d.to_string()))?;
        match msg.topic() {
            TOPIC_CAMERA_INFO => frames.extend(pairer.push_camera_info(&msg.decode::<CameraInfo>()?)),
            TOPIC_OBJECT_CLOUDS => frames.extend(pairer.push_clouds(msg.decode::<ObjectCloudArray>()?)),
            TOPIC_DETECTIONS => frames.extend(pairer.push_detections(msg.decode::<Detection3DArray>()?)),
            TOPIC_GROUND_TRUTH => {
                let g: Detection3DArray = msg.decode()?;
                for o in parse_ground_truth(&g).0 {
                    truth.insert((g.header.stamp.sec, g.header.stamp.nanosec, o.id.clone()), o);
                }
            }
            _ => {}
        }
    }
    frames.extend(pairer.finish());
    let mut count = TruthCount::default();
    let mut out = Vec::new();
    for frame in frames {
        let stamp = frame.header.stamp;
        let Some(camera) = frame.camera else {
            count.unpaired += frame.detections.len();
            continue;
        };
        let mut tf = TruthFrame { camera, detections: Vec::new(), truth: Vec::new() };
        for det in frame.detections {
            match truth.get(&(stamp.sec, stamp.nanosec, det.id.clone())) {
                Some(gt) => {
                    tf.detections.push(det);
                    tf.truth.push(gt.clone());
                }
                None => count.unpaired += 1,
            }
        }
        count.paired += tf.detections.len();
        if !tf.detections.is_empty() {
            out.push(tf);
        }
    }
    Ok((out, count))
}

/// The fit's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitConfig {
    /// Steps to fit (later steps reuse the last step's gains).
    pub steps: usize,
    /// Translation errors are truncated here (cm).
    pub translation_cap_cm: f64,
    /// Rotation errors are truncated here (degrees).
    pub rotation_cap_deg: f64,
    /// Relative size errors (summed over the axes) are truncated here.
    pub size_cap: f64,
    /// Candidate gains: `0, 1/grid, …, 1`. Never above 1: extrapolating the network's
    /// update (tried up to 2) over-corrected sizes on the benchmark (docs/training.md,
    /// "Session 16").
    pub grid: usize,
    /// A category needs at least this many detections to get gains of its own.
    pub min_detections: usize,
    /// The smallest mean improvement (degrees, of the truncated rotation error) that
    /// earns a category an alignment share. Below it the alignment only trades the
    /// network's frame for the prior's, and how far an instance's frame lies from where
    /// it fits the prior best differs from instance to instance by more than that (bottles:
    /// 2.5–4.1° for the train instances, 2.0–9.1° for the test ones;
    /// `examples/prior_alignment.rs`), so the gain does not carry to other instances.
    pub min_align_gain_deg: f64,
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            steps: 4,
            translation_cap_cm: 5.0,
            rotation_cap_deg: 20.0,
            size_cap: 0.5,
            grid: 50,
            min_detections: 30,
            min_align_gain_deg: 0.5,
        }
    }
}

/// The fit of one category at one step: the gains and the mean truncated errors after
/// the step with no update (gain 0), the fitted gain, and the whole update (gain 1).
#[derive(Debug, Clone, PartialEq)]
pub struct StepFit {
    /// The category.
    pub category: Category,
    /// The step (1-based).
    pub step: usize,
    /// Detections the fit used.
    pub n: usize,
    /// The fitted gains.
    pub gain: Gain,
    /// Mean truncated (translation cm, rotation °, size) errors with gain 0.
    pub unchanged: [f64; 3],
    /// The same with the fitted gain.
    pub fitted: [f64; 3],
    /// The same with gain 1.
    pub full: [f64; 3],
}

/// Why calibration could not run.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The bag could not be opened or a message not decoded.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// The bag is damaged.
    #[error("the bag is damaged: {0}")]
    Damaged(String),
    /// No detection could be refined, so nothing can be fitted.
    #[error("no detection with ground truth was refined (check that detections and ground truth share stamps and ids)")]
    NoData,
}

/// One detection's estimate before a step, its full update, and its ground truth.
#[derive(Debug, Clone)]
struct Sample {
    before: PoseEstimate,
    after: PoseEstimate,
    truth: PoseEstimate,
    y_symmetric: bool,
}

/// Fits step gains for `refiner`'s network on `frames`, from the paper's loop (any gains
/// the refiner had are replaced). A category with fewer than `cfg.min_detections`
/// detections at a step gets gain 1 there. Returns the refiner with the fitted gains,
/// the gains (`cfg.steps` entries per fitted category), and one [`StepFit`] per
/// category and step fitted.
pub fn fit_gains(
    mut refiner: GeoRefRefiner,
    frames: &[TruthFrame],
    cfg: &FitConfig,
) -> Result<(GeoRefRefiner, StepGains, Vec<StepFit>), CalibrateError> {
    // Before step k every list holds the gains of steps 1..k.
    let mut gains = StepGains::paper();
    let mut fits = Vec::new();
    for step in 1..=cfg.steps {
        // The gains fitted for the earlier steps, and the whole update at this one.
        let mut probe = gains.clone();
        for list in probe.gains.values_mut() {
            list.push(Gain::ONE);
        }
        refiner = refiner.with_step_gains(probe);
        let mut by_category: BTreeMap<Category, Vec<Sample>> = BTreeMap::new();
        for frame in frames {
            let options = RefineOptions { iterations: step, seed: 0, first_step: 1 };
            for (result, gt) in refiner.refine_batch(&frame.camera, &frame.detections, &options).into_iter().zip(&frame.truth) {
                let Ok(r) = result else { continue };
                let (Some(before), Some(after)) = (r.trajectory.get(step - 1), r.trajectory.get(step)) else { continue };
                let y_symmetric = r.category.is_y_symmetric() || (r.category == Category::Mug && gt.handle_visible == Some(false));
                by_category.entry(r.category).or_default().push(Sample { before: *before, after: *after, truth: gt.estimate, y_symmetric });
            }
        }
        if by_category.is_empty() {
            return Err(CalibrateError::NoData);
        }
        for (category, samples) in by_category {
            if samples.len() < cfg.min_detections {
                continue;
            }
            let fit = fit_step(category, step, &samples, cfg);
            let list = gains.gains.entry(category).or_default();
            list.resize(step - 1, Gain::ONE);
            list.push(fit.gain);
            fits.push(fit);
        }
        for list in gains.gains.values_mut() {
            list.resize(step, Gain::ONE);
        }
    }
    refiner = refiner.with_step_gains(gains.clone());
    Ok((refiner, gains, fits))
}

/// The fit of one category's alignment gain: the mean truncated rotation errors (°)
/// after the last step without the alignment, with the fitted share of its turn, and
/// with the whole turn, of the fit that was chosen (the prior's, or the best of the prior
/// and the instance shapes), and whether it fits the instance shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignFit {
    /// The category.
    pub category: Category,
    /// Detections the fit used.
    pub n: usize,
    /// The fitted share of the alignment's turn (0: not aligned).
    pub gain: f64,
    /// Mean truncated rotation error without the alignment.
    pub unchanged: f64,
    /// The same with the fitted share.
    pub fitted: f64,
    /// The same with the whole turn.
    pub full: f64,
    /// Whether the alignment also fits the category's instance shapes.
    pub shapes: bool,
    /// The margin by which a shape's cost must undercut the prior's
    /// ([`crate::refine::align::chosen_fit`]), fitted on [`SHAPE_MARGINS`] (0 without shapes).
    pub margin: f64,
    /// Mean truncated rotation error at the best share of the prior's fit alone, and of
    /// the best fit among the prior and the instance shapes (`None` without shapes).
    pub prior_vs_shapes: (f64, Option<f64>),
    /// Detections whose own instance was among the shapes and was left out of their fit.
    pub left_out: usize,
    /// For a category the twist search is tried on ([`TWIST_CATEGORIES`]): the mean
    /// truncated rotation error at the best share with the search at its best margin, and
    /// that margin ([`TWIST_MARGINS`]), whether or not the search is kept.
    pub twist_tried: Option<(f64, f64)>,
    /// Whether the prior's fit searches the turn about the axis
    /// ([`crate::refine::align::twist_alternative`]).
    pub twist: bool,
    /// The fitted share of the fitted centre's shift (0: the network's translation is
    /// kept; only an aligned category gets one).
    pub centre: f64,
    /// Mean truncated translation errors (cm) with the network's translation, with the
    /// fitted centre share, and with the whole shift (all 0 for a category not aligned).
    pub centre_errors: [f64; 3],
}

/// The categories whose prior fit [`fit_alignment`] also tries with the twist search: a
/// mug is round but for its handle, so its fit cannot find a wrong turn about its axis
/// out ([`crate::refine::align::twist_alternative`]).
pub const TWIST_CATEGORIES: [Category; 1] = [Category::Mug];

/// The margins by which the twist search's cost must undercut the plain fit's, tried by
/// [`fit_alignment`].
pub const TWIST_MARGINS: [f64; 7] = [0.0, 0.0025, 0.005, 0.01, 0.015, 0.02, 0.03];

/// The margins [`fit_alignment`] tries: a shape's cost (a mean robust residual, 0–1) must
/// undercut the prior's by this much to replace it.
pub const SHAPE_MARGINS: [f64; 9] = [0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05];

/// The instance shape whose size is `size` to 0.1 % on every axis: a detection of that
/// instance (`georef synth` writes an instance's size as its ground truth).
pub fn own_shape(shapes: &[InstanceShape], size: &Vector3<f64>) -> Option<usize> {
    shapes.iter().position(|s| s.size_m.iter().zip(size.iter()).all(|(a, b)| (a - b).abs() <= 1e-3 * a))
}

/// The instance shapes (indices into `shapes`) a detection whose true size is `size` may
/// be fitted with when the calibration leaves its own instance out: every other one. An
/// object of a size no instance has is a stretched instance (`georef synth
/// --size-variants`); its shape in the unit box is its instance's, and the stretch hides
/// which, so it gets none and the prior fits alone.
pub fn shapes_without_own(shapes: &[InstanceShape], size: &Vector3<f64>) -> Vec<usize> {
    own_shape(shapes, size).map_or_else(Vec::new, |own| (0..shapes.len()).filter(|k| *k != own).collect())
}

/// Fits each category's final alignment ([`crate::refine::align`]) after the refiner's
/// steps with `gains`. Every detection is refined once without the alignment; then its
/// cloud is fitted to the category's prior alone and to the best of the prior and the
/// instance shapes, leaving the detection's own instance out ([`shapes_without_own`]; a fit of the very model
/// the cloud was rendered from says nothing of an instance the shapes do not hold); the
/// best shape replaces the prior only when its cost is lower by a margin, the one of
/// [`SHAPE_MARGINS`] whose best share fits best. The shapes are used when, at each
/// variant's best share, they lower the mean truncated rotation error by more than twice
/// its standard error; then the share in `0..=1` that minimises that error is chosen,
/// ties going to the smaller share (an alignment that does not help is not run). Returns
/// `gains` with the fitted shares and shape choices, and every detection refined to the
/// end with them ([`Finished`], for [`fit_extent`]).
pub fn fit_alignment(
    refiner: GeoRefRefiner,
    frames: &[TruthFrame],
    gains: StepGains,
    cfg: &FitConfig,
) -> Result<(StepGains, Vec<AlignFit>, Vec<Finished>), CalibrateError> {
    let options = RefineOptions { iterations: cfg.steps, seed: 0, first_step: 1 };
    let plain = StepGains {
        align: BTreeMap::new(),
        align_shapes: BTreeMap::new(),
        align_centre: BTreeMap::new(),
        align_twist: BTreeMap::new(),
        extent: BTreeMap::new(),
        ..gains.clone()
    };
    let refiner = refiner.with_step_gains(plain.clone());
    let priors = refiner.priors();
    // Per category: the prior, then each instance shape.
    let shapes: BTreeMap<Category, Vec<AlignPrior>> =
        Category::ALL.iter().filter_map(|c| Some((*c, AlignPrior::of_category(&priors, *c, true)?))).collect();
    // Each detection's sample with the prior's fit, and the prior's and the best other
    // shape's fits (for the margin) when the category has shapes.
    type Fits = (Option<Alignment>, Option<(usize, Alignment)>);
    type Entry = (Sample, Option<Alignment>, Option<Fits>, Vec<Point3<f32>>, Option<(usize, Alignment)>);
    let mut by_category: BTreeMap<Category, Vec<Entry>> = BTreeMap::new();
    let mut left_out: BTreeMap<Category, usize> = BTreeMap::new();
    for frame in frames {
        let results = refiner.refine_batch(&frame.camera, &frame.detections, &options);
        for ((det, gt), r) in frame.detections.iter().zip(&frame.truth).zip(results) {
            let Ok(r) = r else { continue };
            let (Some(before), Some(list)) = (r.trajectory.last().copied(), shapes.get(&r.category)) else { continue };
            let category = r.category;
            let align_cfg = AlignConfig::of_category(category);
            let fit = |s: &AlignPrior| aligned_rotation(&align_cfg, s, &det.points, &before.rotation, &before.translation, &before.size);
            let prior = fit(&list[0]);
            let after = PoseEstimate { rotation: prior.map_or(before.rotation, |a| a.rotation), ..before };
            let with_shapes = (list.len() > 1).then(|| {
                let instances = priors.shapes(category);
                *left_out.entry(category).or_default() += usize::from(own_shape(instances, &gt.estimate.size).is_some());
                let others = shapes_without_own(instances, &gt.estimate.size).into_iter().map(|k| k + 1);
                (prior, best_fit(others.map(|k| (k, fit(&list[k])))))
            });
            let twist = TWIST_CATEGORIES
                .contains(&category)
                .then(|| twist_alternative(&align_cfg, &list[0], &det.points, &before.rotation, &before.translation, &before.size))
                .flatten();
            let y_symmetric = category.is_y_symmetric() || (category == Category::Mug && gt.handle_visible == Some(false));
            by_category.entry(category).or_default().push((Sample { before, after, truth: gt.estimate, y_symmetric }, prior, with_shapes, det.points.clone(), twist));
        }
    }
    if by_category.is_empty() {
        return Err(CalibrateError::NoData);
    }
    // Each detection with the pose the refiner will return; its cloud moves along.
    fn finish(category: Category, samples: Vec<Entry>, poses: Vec<PoseEstimate>) -> impl Iterator<Item = Finished> {
        samples.into_iter().zip(poses).map(move |((s, _, _, cloud, _), pose)| Finished { category, pose, truth: s.truth, y_symmetric: s.y_symmetric, cloud })
    }
    let mut out = plain;
    let (mut fits, mut finished) = (Vec::new(), Vec::new());
    for (category, samples) in by_category {
        // The network's poses, replaced below where the alignment applies.
        let mut poses: Vec<PoseEstimate> = samples.iter().map(|(s, _, _, _, _)| s.before).collect();
        if samples.len() < cfg.min_detections {
            finished.extend(finish(category, samples, poses));
            continue;
        }
        let prior: Vec<Sample> = samples.iter().map(|(s, _, _, _, _)| s.clone()).collect();
        let ShareFit { fit: mut chosen, errors: prior_errors } = fit_share(category, &prior, cfg);
        // With the shapes: at each margin of the grid the detections' rotations, and the
        // margin whose best share fits best (ties to the smaller margin).
        let with_margin = |margin: f64| -> Option<Vec<Sample>> {
            samples
                .iter()
                .map(|(s, _, w, _, _)| {
                    let (prior, shape) = (*w)?;
                    let rotation = chosen_fit(prior, shape, margin).map_or(s.before.rotation, |(_, a)| a.rotation);
                    Some(Sample { after: PoseEstimate { rotation, ..s.before }, ..s.clone() })
                })
                .collect()
        };
        let best_margin = SHAPE_MARGINS
            .iter()
            .filter_map(|m| Some((*m, fit_share(category, &with_margin(*m)?, cfg))))
            .min_by(|a, b| a.1.fit.prior_vs_shapes.0.total_cmp(&b.1.fit.prior_vs_shapes.0).then(a.0.total_cmp(&b.0)));
        if let Some((margin, with)) = best_margin {
            chosen.prior_vs_shapes.1 = Some(with.fit.prior_vs_shapes.0);
            chosen.left_out = left_out.get(&category).copied().unwrap_or(0);
            // Each detection's error at either variant's best share: the shapes must win
            // by more than twice the standard error of the paired differences.
            let d: Vec<f64> = prior_errors.iter().zip(&with.errors).map(|(p, w)| p - w).collect();
            if significant(&d) {
                chosen = AlignFit { shapes: true, margin, prior_vs_shapes: chosen.prior_vs_shapes, left_out: chosen.left_out, ..with.fit };
            }
        }
        // The twist search, for a category fitted to its prior: the fit each margin keeps
        // (applied from the start it came from), the margin whose best share fits best,
        // kept when it beats the plain fit by more than twice the standard error.
        let twisted = |margin: f64| -> Vec<(Matrix3<f64>, Option<Alignment>)> {
            samples
                .iter()
                .map(|(s, prior, _, _, alt)| {
                    chosen_fit(*prior, *alt, margin).map_or((s.before.rotation, None), |(k, a)| (twist_start(&s.before.rotation, k), Some(a)))
                })
                .collect()
        };
        let as_samples = |fits: &[(Matrix3<f64>, Option<Alignment>)]| -> Vec<Sample> {
            samples
                .iter()
                .zip(fits)
                .map(|((s, _, _, _, _), (from, a))| Sample {
                    before: PoseEstimate { rotation: *from, ..s.before },
                    after: PoseEstimate { rotation: a.map_or(*from, |a| a.rotation), ..s.before },
                    ..s.clone()
                })
                .collect()
        };
        let mut twist_margin = None;
        if !chosen.shapes && samples.iter().any(|e| e.4.is_some()) {
            let best = TWIST_MARGINS
                .iter()
                .map(|m| (*m, fit_share(category, &as_samples(&twisted(*m)), cfg)))
                .min_by(|a, b| a.1.fit.prior_vs_shapes.0.total_cmp(&b.1.fit.prior_vs_shapes.0).then(a.0.total_cmp(&b.0)));
            if let Some((margin, with)) = best {
                chosen.twist_tried = Some((with.fit.prior_vs_shapes.0, margin));
                let d: Vec<f64> = prior_errors.iter().zip(&with.errors).map(|(p, w)| p - w).collect();
                if significant(&d) && with.fit.gain > 0.0 {
                    chosen = AlignFit { twist: true, unchanged: chosen.unchanged, prior_vs_shapes: chosen.prior_vs_shapes, twist_tried: chosen.twist_tried, left_out: chosen.left_out, ..with.fit };
                    twist_margin = Some(margin);
                }
            }
        }
        if chosen.gain > 0.0 {
            out.align.insert(category, chosen.gain);
            if chosen.shapes {
                out.align_shapes.insert(category, chosen.margin);
            }
            if let Some(m) = twist_margin {
                out.align_twist.insert(category, m);
            }
            // The fit the refiner will use, with the rotation its share is applied from:
            // the shapes' at the margin, the twist search's, or the prior's.
            let used: Vec<(Matrix3<f64>, Option<Alignment>)> = match twist_margin {
                Some(m) => twisted(m),
                None => samples
                    .iter()
                    .map(|(s, prior, w, _, _)| {
                        let fit = match (chosen.shapes, w) {
                            (true, Some((p, shape))) => chosen_fit(*p, *shape, chosen.margin).map(|(_, a)| a),
                            _ => *prior,
                        };
                        (s.before.rotation, fit)
                    })
                    .collect(),
            };
            let centres: Vec<(Sample, Option<Vector3<f64>>)> =
                samples.iter().zip(&used).map(|((s, _, _, _, _), (_, fit))| (s.clone(), fit.map(|a| a.translation))).collect();
            let (share, errors) = fit_centre_share(&centres, cfg);
            if share > 0.0 {
                out.align_centre.insert(category, share);
            }
            chosen.centre = share;
            chosen.centre_errors = errors;
            // The turn's share and the centre's, as `GeoRefRefiner` applies them.
            for ((pose, (s, _, _, _, _)), (from, fit)) in poses.iter_mut().zip(&samples).zip(&used) {
                if let Some(a) = fit {
                    pose.rotation = applied_rotation(category, from, &a.rotation, chosen.gain);
                    pose.translation = s.before.translation + (a.translation - s.before.translation) * share;
                }
            }
        }
        fits.push(chosen);
        finished.extend(finish(category, samples, poses));
    }
    Ok((out, fits, finished))
}

/// One detection refined to the end as the refiner will refine it with the fitted gains
/// and alignment (each detection's own instance left out of its fit), with its truth and
/// its observed points: what [`fit_extent`] grows.
#[derive(Debug, Clone)]
pub struct Finished {
    /// The category.
    pub category: Category,
    /// The pose after the last step and the final alignment.
    pub pose: PoseEstimate,
    /// The ground truth.
    pub truth: PoseEstimate,
    /// Whether its rotation about y is free (as [`rotation_error_deg`] and [`box_iou`] score it).
    pub y_symmetric: bool,
    /// The observed points (camera frame).
    pub cloud: Vec<Point3<f32>>,
}

/// The settings [`fit_extent`] tries: quantiles × gates.
pub const EXTENT_QUANTILES: [f64; 3] = [0.01, 0.02, 0.05];
/// See [`EXTENT_QUANTILES`].
pub const EXTENT_GATES: [f64; 3] = [1.15, 1.3, 1.5];

/// The fit of one category's box growth ([`crate::refine::extent`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ExtentFit {
    /// The category.
    pub category: Category,
    /// Detections the fit used.
    pub n: usize,
    /// The settings chosen (`None`: the box is kept).
    pub extent: Option<Extent>,
    /// Mean truncated translation errors (cm) with the box kept, and grown with the best
    /// settings of the grid (whether or not they are kept).
    pub translation: [f64; 2],
    /// Mean box errors, 1 − the benchmark's 3D IoU ([`box_iou`]), the same two ways.
    pub box_error: [f64; 2],
    /// The shares of boxes with an IoU of at least 0.75 (the benchmark's IoU75), the same
    /// two ways.
    pub iou75: [f64; 2],
}

/// For each category with a definite orientation, of the settings of the grid
/// ([`EXTENT_QUANTILES`] × [`EXTENT_GATES`]) whose grown boxes do not raise the mean box
/// error (1 − the benchmark's IoU), those that give the lowest mean truncated translation
/// error, kept only if they lower it by more than twice the standard error of the paired
/// differences; ties go to the earlier settings.
///
/// A body of revolution (bottle, bowl, can) is left out: its box's x and z faces lie
/// where the network happened to turn it about its axis, not on sides of the object, and
/// its size is its height and one diameter, which a face-by-face growth does not keep
/// equal (docs/training.md, "Session 25").
pub fn fit_extent(finished: &[Finished], cfg: &FitConfig) -> (BTreeMap<Category, Extent>, Vec<ExtentFit>) {
    let mut by_category: BTreeMap<Category, Vec<&Finished>> = BTreeMap::new();
    for f in finished {
        by_category.entry(f.category).or_default().push(f);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (mut chosen, mut fits) = (BTreeMap::new(), Vec::new());
    for (category, samples) in by_category {
        if samples.len() < cfg.min_detections || category.is_y_symmetric() {
            continue;
        }
        // Each detection's truncated translation error, the mean box error and the IoU75 share.
        let errors = |extent: Option<&Extent>| -> (Vec<f64>, f64, f64) {
            let poses: Vec<PoseEstimate> = samples.iter().map(|f| extent.map_or(f.pose, |e| e.contain(&f.cloud, &f.pose))).collect();
            let t = poses.iter().zip(&samples).map(|(p, f)| ((p.translation - f.truth.translation).norm() * 100.0).min(cfg.translation_cap_cm)).collect();
            let iou: Vec<f64> = poses.iter().zip(&samples).map(|(p, f)| box_iou(p, &f.truth, f.y_symmetric)).collect();
            let box_error: Vec<f64> = iou.iter().map(|i| 1.0 - i).collect();
            (t, mean(&box_error), iou.iter().filter(|i| **i >= 0.75).count() as f64 / iou.len() as f64)
        };
        let (kept, kept_box, kept_75) = errors(None);
        let grid = EXTENT_QUANTILES.iter().flat_map(|&quantile| EXTENT_GATES.iter().map(move |&gate| Extent { quantile, gate }));
        let mut best: Option<(Extent, Vec<f64>, f64, f64)> = None;
        for extent in grid {
            let (t, b, i75) = errors(Some(&extent));
            if b <= kept_box && best.as_ref().is_none_or(|(_, bt, _, _)| mean(&t) < mean(bt) - 1e-12) {
                best = Some((extent, t, b, i75));
            }
        }
        let Some((extent, grown, grown_box, grown_75)) = best else {
            let (t, b, i) = ([mean(&kept); 2], [kept_box; 2], [kept_75; 2]);
            fits.push(ExtentFit { category, n: samples.len(), extent: None, translation: t, box_error: b, iou75: i });
            continue;
        };
        let d: Vec<f64> = kept.iter().zip(&grown).map(|(k, g)| k - g).collect();
        let use_it = significant(&d);
        if use_it {
            chosen.insert(category, extent);
        }
        fits.push(ExtentFit {
            category,
            n: samples.len(),
            extent: use_it.then_some(extent),
            translation: [mean(&kept), mean(&grown)],
            box_error: [kept_box, grown_box],
            iou75: [kept_75, grown_75],
        });
    }
    (chosen, fits)
}

/// Whether the mean of `d` exceeds twice its standard error.
fn significant(d: &[f64]) -> bool {
    let n = d.len() as f64;
    let m = d.iter().sum::<f64>() / n;
    let sd = (d.iter().map(|g| (g - m) * (g - m)).sum::<f64>() / (d.len().max(2) - 1) as f64).sqrt();
    m > 2.0 * sd / n.sqrt()
}

/// A share's fit: the [`AlignFit`] (without shapes; its `prior_vs_shapes.0` is the mean
/// truncated error at the best share on the grid, whether or not it is kept), and each
/// detection's error at that share.
struct ShareFit {
    fit: AlignFit,
    errors: Vec<f64>,
}

/// The share on the grid `1/grid, …, 1` whose `error` is lowest, with that error, ties
/// to the smaller share; `(at_zero, 0)` when none is lower than `at_zero`.
fn grid_minimum(cfg: &FitConfig, at_zero: f64, error: impl Fn(f64) -> f64) -> (f64, f64) {
    let mut best = (at_zero, 0.0);
    for i in 1..=cfg.grid {
        let share = i as f64 / cfg.grid as f64;
        let e = error(share);
        if e < best.0 - 1e-12 {
            best = (e, share);
        }
    }
    best
}

/// The share of the alignment's turn (`before` → `after`) that minimises the mean
/// truncated rotation error of `samples`, on the grid, ties to the smaller share.
fn fit_share(category: Category, samples: &[Sample], cfg: &FitConfig) -> ShareFit {
    // Each detection's truncated rotation error with `share` of its turn.
    let errors = |share: f64| -> Vec<f64> {
        samples
            .iter()
            .map(|s| {
                let r = applied_rotation(category, &s.before.rotation, &s.after.rotation, share);
                rotation_error_deg(&r, &s.truth.rotation, s.y_symmetric).min(cfg.rotation_cap_deg)
            })
            .collect()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let base = errors(0.0);
    let unchanged = mean(&base);
    let best = grid_minimum(cfg, unchanged, |share| mean(&errors(share)));
    let at_best = errors(best.1);
    // The share is kept only if its improvement is more than twice its standard error
    // over these detections (a category whose points barely inform the fit must not
    // get a share from noise) and at least `min_align_gain_deg`.
    let gain: Vec<f64> = base.iter().zip(&at_best).map(|(b, a)| b - a).collect();
    let m = mean(&gain);
    let kept = if !significant(&gain) || m < cfg.min_align_gain_deg { (unchanged, 0.0) } else { best };
    ShareFit {
        fit: AlignFit {
            category,
            n: samples.len(),
            gain: kept.1,
            unchanged,
            fitted: kept.0,
            full: mean(&errors(1.0)),
            shapes: false,
            margin: 0.0,
            prior_vs_shapes: (best.0, None),
            left_out: 0,
            twist_tried: None,
            twist: false,
            centre: 0.0,
            centre_errors: [0.0; 3],
        },
        errors: at_best,
    }
}

/// The share of the fitted centre's shift (`before`'s translation → the centre; a
/// detection without a fit keeps its translation) that minimises the mean truncated
/// translation error, on the grid, ties to the smaller share; 0 unless its improvement
/// exceeds twice its standard error. Returns the share and the mean errors with no
/// shift, with the share, and with the whole shift.
fn fit_centre_share(samples: &[(Sample, Option<Vector3<f64>>)], cfg: &FitConfig) -> (f64, [f64; 3]) {
    let errors = |share: f64| -> Vec<f64> {
        samples
            .iter()
            .map(|(s, centre)| {
                let t = s.before.translation + centre.map_or_else(Vector3::zeros, |c| (c - s.before.translation) * share);
                ((t - s.truth.translation).norm() * 100.0).min(cfg.translation_cap_cm)
            })
            .collect()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let base = errors(0.0);
    let best = grid_minimum(cfg, mean(&base), |share| mean(&errors(share)));
    let gain: Vec<f64> = base.iter().zip(&errors(best.1)).map(|(b, a)| b - a).collect();
    let share = if best.1 > 0.0 && significant(&gain) { best.1 } else { 0.0 };
    (share, [mean(&base), mean(&errors(share)), mean(&errors(1.0))])
}

/// The three gains of one category at one step, each by a grid search.
fn fit_step(category: Category, step: usize, samples: &[Sample], cfg: &FitConfig) -> StepFit {
    let grid: Vec<f64> = (0..=cfg.grid).map(|i| i as f64 / cfg.grid as f64).collect();
    let mean_error = |gain: Gain| -> [f64; 3] {
        let mut sum = [0.0; 3];
        for s in samples {
            let delta = s.after.rotation * s.before.rotation.transpose();
            let (r, t, sz) = gain.apply(&s.before.rotation, &s.before.translation, &s.before.size, &delta, &s.after.translation, &s.after.size);
            sum[0] += ((t - s.truth.translation).norm() * 100.0).min(cfg.translation_cap_cm);
            sum[1] += rotation_error_deg(&r, &s.truth.rotation, s.y_symmetric).min(cfg.rotation_cap_deg);
            sum[2] += (sz - s.truth.size).component_div(&s.truth.size).abs().sum().min(cfg.size_cap);
        }
        sum.map(|v| v / samples.len() as f64)
    };
    // Each error depends only on its own gain, so the three searches are independent;
    // ties go to the larger gain (the network's own update).
    let best = |axis: usize, with: fn(f64) -> Gain| -> f64 {
        let mut best = (f64::INFINITY, 1.0);
        for &g in grid.iter().rev() {
            let e = mean_error(with(g))[axis];
            if e < best.0 - 1e-12 {
                best = (e, g);
            }
        }
        best.1
    };
    let gain = Gain {
        translation: best(0, |g| Gain { translation: g, ..Gain::ONE }),
        rotation: best(1, |g| Gain { rotation: g, ..Gain::ONE }),
        size: best(2, |g| Gain { size: g, ..Gain::ONE }),
    };
    StepFit {
        category,
        step,
        n: samples.len(),
        gain,
        unchanged: mean_error(Gain { translation: 0.0, rotation: 0.0, size: 0.0 }),
        fitted: mean_error(gain),
        full: mean_error(Gain::ONE),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    fn pose(deg: f64, x: f64, size: f64) -> PoseEstimate {
        PoseEstimate {
            rotation: Rotation3::from_axis_angle(&Vector3::x_axis(), deg.to_radians()).into_inner(),
            translation: Vector3::new(x, 0.0, 1.0),
            size: Vector3::repeat(size),
        }
    }

    #[test]
    fn the_fit_finds_the_share_of_an_update_that_lands_on_the_truth() {
        // Every update overshoots: translation by 2x, rotation by 4x, size exactly right.
        let samples: Vec<Sample> = (0..40)
            .map(|i| {
                let e = 0.01 + 0.0005 * i as f64;
                Sample {
                    before: pose(2.0 + 0.1 * i as f64, e, 0.12),
                    after: pose(-3.0 * (2.0 + 0.1 * i as f64), -e, 0.1),
                    truth: pose(0.0, 0.0, 0.1),
                    y_symmetric: false,
                }
            })
            .collect();
        let fit = fit_step(Category::Camera, 1, &samples, &FitConfig::default());
        assert!((fit.gain.translation - 0.5).abs() < 1e-9, "{fit:?}");
        assert!((fit.gain.rotation - 0.24).abs() < 0.021, "{fit:?}");
        assert_eq!(fit.gain.size, 1.0, "{fit:?}");
        assert!(fit.fitted[0] < 1e-9 && fit.full[0] > 1.0 && fit.unchanged[0] > 1.0, "{fit:?}");
    }

    #[test]
    fn an_update_that_only_hurts_gets_gain_zero() {
        let samples: Vec<Sample> = (0..40)
            .map(|i| Sample {
                before: pose(0.0, 0.0, 0.1),
                after: pose(5.0, 0.01 + 0.001 * i as f64, 0.13),
                truth: pose(0.0, 0.0, 0.1),
                y_symmetric: false,
            })
            .collect();
        let fit = fit_step(Category::Laptop, 2, &samples, &FitConfig::default());
        assert_eq!((fit.gain.translation, fit.gain.rotation, fit.gain.size), (0.0, 0.0, 0.0), "{fit:?}");
    }

    #[test]
    fn a_detection_is_recognised_as_the_instance_of_its_size() {
        let priors = crate::priors::Priors::load_dir(&crate::priors::Priors::shipped_dir()).unwrap();
        let mugs = priors.shapes(Category::Mug);
        let vignesh = mugs.iter().position(|s| s.name == "mug_vignesh").unwrap();
        // As a bag stores it: f64 through a message, so not bit-identical.
        let size = Vector3::new(0.140305, 0.102444, 0.08377).map(|v| (v as f32) as f64);
        assert_eq!(own_shape(mugs, &size), Some(vignesh));
        // Another instance, or this one with a size estimate 1 % off, is none of them.
        assert_eq!(own_shape(mugs, &(size * 1.01)), None);
        assert_eq!(own_shape(mugs, &Vector3::new(0.1, 0.1, 0.1)), None);
        assert_eq!(own_shape(&[], &size), None);
        let others = shapes_without_own(mugs, &size);
        assert_eq!(others.len(), mugs.len() - 1);
        assert!(!others.contains(&vignesh));
        assert!(shapes_without_own(mugs, &(size * 1.2)).is_empty(), "a stretched mug could be any of them");
    }

    #[test]
    fn the_alignment_share_lands_on_the_truth_and_noise_gets_none() {
        // Every alignment turns 8° past a truth 4° away: half of the turn is right.
        let lands: Vec<Sample> = (0..40)
            .map(|i| Sample {
                before: pose(4.0 + 0.05 * i as f64, 0.0, 0.1),
                after: pose(-4.0 - 0.05 * i as f64, 0.0, 0.1),
                truth: pose(0.0, 0.0, 0.1),
                y_symmetric: false,
            })
            .collect();
        let fit = fit_share(Category::Mug, &lands, &FitConfig::default()).fit;
        assert!((fit.gain - 0.5).abs() < 1e-9 && fit.fitted < 1e-6 && fit.unchanged > 4.0, "{fit:?}");
        // Turns that help half the detections by as much as they hurt the other half,
        // plus one that helps a little: a mean gain well inside its standard error.
        let noise: Vec<Sample> = (0..40)
            .map(|i| {
                let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                let to = if i == 0 { 1.5 } else { 3.0 + sign * 2.0 };
                Sample { before: pose(3.0, 0.0, 0.1), after: pose(to, 0.0, 0.1), truth: pose(0.0, 0.0, 0.1), y_symmetric: false }
            })
            .collect();
        let fit = fit_share(Category::Bowl, &noise, &FitConfig::default()).fit;
        assert_eq!(fit.gain, 0.0, "{fit:?}");
        assert_eq!(fit.fitted, fit.unchanged, "{fit:?}");
        // Every detection gains 0.3°: consistent, but too small to carry to other
        // instances; the same gain at 0.8° earns a share.
        let small = |by: f64| -> Vec<Sample> {
            (0..40)
                .map(|i| Sample {
                    before: pose(2.0 + 0.01 * i as f64, 0.0, 0.1),
                    after: pose(2.0 + 0.01 * i as f64 - by, 0.0, 0.1),
                    truth: pose(0.0, 0.0, 0.1),
                    y_symmetric: false,
                })
                .collect()
        };
        assert_eq!(fit_share(Category::Bottle, &small(0.3), &FitConfig::default()).fit.gain, 0.0);
        assert_eq!(fit_share(Category::Bottle, &small(0.8), &FitConfig::default()).fit.gain, 1.0);
    }

    #[test]
    fn the_centre_share_lands_on_the_truth_and_noise_gets_none() {
        let cfg = FitConfig::default();
        // Every fitted centre lies 2 cm past a truth 2 cm away, on the other side: half the
        // shift is right; a detection without a fit keeps its translation.
        let mut lands: Vec<(Sample, Option<Vector3<f64>>)> = (0..40)
            .map(|i| {
                let off = 0.02 + 0.0005 * i as f64;
                let s = Sample { before: pose(0.0, off, 0.1), after: pose(0.0, off, 0.1), truth: pose(0.0, 0.0, 0.1), y_symmetric: false };
                (s, Some(Vector3::new(-off, 0.0, 1.0)))
            })
            .collect();
        lands.push((lands[0].0.clone(), None));
        let (share, errors) = fit_centre_share(&lands, &cfg);
        assert!((share - 0.5).abs() < 1e-9, "{share}");
        assert!(errors[1] < 0.1 && errors[0] > 2.0 && (errors[2] - errors[0]).abs() < 0.1, "{errors:?}");
        // Centres that help half the detections by as much as they hurt the other half.
        let noise: Vec<(Sample, Option<Vector3<f64>>)> = (0..40)
            .map(|i| {
                let s = Sample { before: pose(0.0, 0.02, 0.1), after: pose(0.0, 0.02, 0.1), truth: pose(0.0, 0.0, 0.1), y_symmetric: false };
                let to = if i % 2 == 0 { 0.0 } else { 0.04 };
                (s, Some(Vector3::new(to, 0.0, 1.0)))
            })
            .collect();
        let (share, errors) = fit_centre_share(&noise, &cfg);
        assert_eq!(share, 0.0);
        assert_eq!(errors[1], errors[0]);
    }

    #[test]
    fn a_box_too_short_for_its_points_is_grown_and_a_body_of_revolution_is_not_tried() {
        // The true box reaches 3 cm past the estimate's +x face (a lens the network did not
        // see in training); the points cover the true box's faces, with a little noise.
        let finished = |category: Category, k: usize| -> Finished {
            let truth = PoseEstimate { translation: Vector3::new(0.01 * k as f64 / 40.0, 0.0, 1.0), ..pose(0.0, 0.0, 0.1) };
            let estimate = PoseEstimate {
                translation: truth.translation - Vector3::new(0.015, 0.0, 0.0),
                size: Vector3::new(0.07, 0.1, 0.1),
                ..truth
            };
            let cloud = (0..400)
                .map(|i| {
                    let f = |m: usize| ((i * m) % 97) as f64 / 96.0 - 0.5;
                    let jitter = 0.0005 * (((i * 7 + k) % 5) as f64 - 2.0);
                    Point3::from((truth.translation + truth.size.component_mul(&Vector3::new(f(1), f(13), f(29))) + Vector3::repeat(jitter)).cast::<f32>())
                })
                .collect();
            Finished { category, pose: estimate, truth, y_symmetric: category.is_y_symmetric(), cloud }
        };
        let samples: Vec<Finished> =
            (0..40).flat_map(|k| [finished(Category::Camera, k), finished(Category::Bottle, k)]).collect();
        let (chosen, fits) = fit_extent(&samples, &FitConfig::default());
        let camera = chosen.get(&Category::Camera).expect("the camera's box is grown");
        assert!(camera.check().is_ok());
        let fit = fits.iter().find(|f| f.category == Category::Camera).unwrap();
        // The gate bounds a face's move to (gate − 1) half-sizes: the 3 cm are not all recovered.
        assert!(fit.translation[1] < 0.6 * fit.translation[0], "{fit:?}");
        assert!(fit.box_error[1] < fit.box_error[0], "{fit:?}");
        assert!(!chosen.contains_key(&Category::Bottle) && fits.iter().all(|f| f.category != Category::Bottle));
        // A box that already holds its points gets nothing.
        let held: Vec<Finished> = (0..40).map(|k| Finished { pose: finished(Category::Laptop, k).truth, ..finished(Category::Laptop, k) }).collect();
        let (chosen, _) = fit_extent(&held, &FitConfig::default());
        assert!(chosen.is_empty(), "{chosen:?}");
    }
}
