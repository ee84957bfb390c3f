//! The training loop: per iteration a fresh batch, up to four refinement steps with
//! the estimate detached between steps and every step's loss back-propagated, one
//! AdamW update; periodic evaluation on a fixed held-out set, checkpoints.

use super::batch::{make_batch, Batch, BatchError, Sample};
use super::loss::{step_loss, LossSpec, LossValues, RotLoss};
use super::noise::{Augment, InitNoise};
use super::optim::{AdamW, Schedule};
use super::pose::{apply_update, focalize, PoseBatch};
use crate::geometry::PoseEstimate;
use crate::model::HeadOutputs;
use crate::priors::Priors;
use candle_core::{Device, Tensor};
use nalgebra::Rotation3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What the loop needs of the network: a differentiable step on focalized inputs.
pub trait Network {
    /// `obs` (B, N, 3) = O − t0, `prior` (B, N, 3) = R0 (s0 ⊙ p), `size` (B, 3) = s0.
    fn forward_train(&self, obs: &Tensor, prior: &Tensor, size: &Tensor) -> candle_core::Result<HeadOutputs>;
    /// Points per cloud.
    fn num_points(&self) -> usize;
}

/// Where training samples come from (synthetic views of the train instances).
pub trait SampleSource {
    /// Draws one sample; the same RNG state gives the same sample.
    fn draw(&self, rng: &mut ChaCha8Rng) -> anyhow::Result<Sample>;
}

/// Everything that defines a run besides the network's widths.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// The run's seed (data, noise, augmentation, initial weights).
    pub seed: u64,
    /// Samples per batch.
    pub batch: usize,
    /// Total iterations (the schedule's length).
    pub iterations: u64,
    /// Refinement steps per sample at full warm-up (the release: 4).
    pub steps: usize,
    /// Iterations over which the step count grows linearly from 1 to `steps`.
    pub step_warmup: u64,
    /// Which of the unrolled steps are back-propagated.
    pub step_sampling: StepSampling,
    /// The learning-rate schedule.
    pub schedule: Schedule,
    /// The initial-pose distribution.
    pub noise: InitNoise,
    /// The augmentations.
    pub augment: Augment,
    /// Focal lengths of the (synthetic) camera.
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// Largest global L2 norm of the gradient; larger gradients are scaled down to it
    /// (`None`: no clipping; runs saved before the option existed had none).
    #[serde(default)]
    pub clip_grad: Option<f64>,
    /// Learning-rate factors of the heads' output rows (see [`OutputGains`]).
    #[serde(default)]
    pub output_gains: OutputGains,
    /// The non-symmetric entries' rotation loss (runs saved before the option existed
    /// used the release's, `angular`).
    #[serde(default)]
    pub rot_loss: RotLoss,
    /// The translation terms' weight in the loss (see [`LossSpec::trans_weight`]; runs
    /// saved before the option existed used the release's, 1).
    #[serde(default = "unit_factor")]
    pub trans_loss_weight: f64,
}

impl TrainConfig {
    /// How this run combines a step's losses.
    pub fn loss_spec(&self) -> LossSpec {
        LossSpec { rot: self.rot_loss, trans_weight: self.trans_loss_weight }
    }
}

/// Learning-rate factors for the rows of the heads' output convs.
///
/// Adam moves every weight by about the learning rate per step, so an output moves by
/// about `lr · Σ|activation|` whatever its unit. The outputs' useful ranges differ a
/// hundredfold: (vx, vy) are pixels (tens), `vz` a depth ratio near 1 (±0.05), `Δs`
/// metres (±0.03), rot6d entries (±0.3). A factor per output puts each on its own scale;
/// for Adam it equals training `w / factor` instead of `w`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OutputGains {
    /// `ts_head.head_t` rows x and y.
    pub xy: f64,
    /// `ts_head.head_t` row z.
    pub z: f64,
    /// `ts_head.head_s`, all rows.
    pub size: f64,
    /// `rot_head.rot_head_x` and `rot_head.rot_head_y`, all rows (runs saved before
    /// the option existed had none).
    #[serde(default = "unit_factor")]
    pub rot: f64,
}

fn unit_factor() -> f64 {
    1.0
}

impl Default for OutputGains {
    /// No scaling (runs saved before the option existed).
    fn default() -> Self {
        OutputGains { xy: 1.0, z: 1.0, size: 1.0, rot: 1.0 }
    }
}

/// Applies `cfg.output_gains` to the output convs of the heads.
pub fn apply_lr_gains(opt: &mut AdamW, cfg: &TrainConfig) -> candle_core::Result<()> {
    let g = cfg.output_gains;
    let dev = Device::Cpu;
    let rows = |r: [f64; 3]| -> candle_core::Result<Tensor> { Tensor::new(&[r[0] as f32, r[1] as f32, r[2] as f32], &dev) };
    let heads = [
        ("ts_head.head_t", [g.xy, g.xy, g.z]),
        ("ts_head.head_s", [g.size; 3]),
        ("rot_head.rot_head_x", [g.rot; 3]),
        ("rot_head.rot_head_y", [g.rot; 3]),
    ];
    for (head, r) in heads {
        if r == [1.0; 3] {
            continue;
        }
        // neck.0.weight is (3, D, 1) and its bias (3): the factor varies along the first axis.
        opt.set_gain(&format!("{head}.neck.0.weight"), rows(r)?.reshape((3, 1, 1))?)?;
        opt.set_gain(&format!("{head}.neck.0.bias"), rows(r)?)?;
    }
    Ok(())
}

/// Which refinement steps of an iteration carry gradients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum StepSampling {
    /// The release: all steps, each step's loss back-propagated.
    All,
    /// A suffix of the steps: the first back-propagated step is drawn uniformly among
    /// the unrolled ones, the steps before it run without keeping their graphs, and it
    /// and every later step carry gradients. Since the estimate is detached between
    /// steps, step k's loss (0-based, of n) enters the gradient with probability
    /// (k + 1) / n, so the later steps, which decide the final accuracy, weigh more;
    /// on average (n + 1) / 2 of the n steps are back-propagated. Runs saved before
    /// the rename spell it `one`.
    #[serde(alias = "one")]
    Tail,
}

impl TrainConfig {
    /// Refinement steps trained at iteration `it`.
    pub fn steps_at(&self, it: u64) -> usize {
        if self.step_warmup == 0 || self.steps <= 1 {
            return self.steps.max(1);
        }
        let extra = (self.steps as u64 - 1) * it / self.step_warmup;
        (1 + extra as usize).min(self.steps)
    }
}

/// The RNG of iteration `it`: seeding per iteration makes a resumed run draw exactly
/// the batches the uninterrupted one would have.
pub fn iteration_rng(seed: u64, it: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(it.wrapping_add(1));
    r
}

/// Runs `steps` refinement steps from the batch's initial estimate; returns the
/// sum of the step losses (a graph to back-propagate), each step's values and the
/// estimate after every step (detached).
pub fn unroll<N: Network + ?Sized>(
    net: &N,
    batch: &Batch,
    steps: usize,
    loss: impl Into<LossSpec>,
    fx: f64,
    fy: f64,
) -> candle_core::Result<(Tensor, Vec<LossValues>, Vec<PoseBatch>)> {
    unroll_from(net, batch, steps, 0, loss, fx, fy)
}

/// [`unroll`] where only the steps from index `first_grad` on enter the returned
/// loss; the earlier ones are run and reported but their outputs are detached at
/// once, so their graphs are freed immediately.
pub fn unroll_from<N: Network + ?Sized>(
    net: &N,
    batch: &Batch,
    steps: usize,
    first_grad: usize,
    loss: impl Into<LossSpec>,
    fx: f64,
    fy: f64,
) -> candle_core::Result<(Tensor, Vec<LossValues>, Vec<PoseBatch>)> {
    let loss = loss.into();
    let mut pose = batch.initial.clone();
    let mut total: Option<Tensor> = None;
    let mut values = Vec::with_capacity(steps);
    let mut poses = Vec::with_capacity(steps);
    for step in 0..steps {
        let (obs, prior) = focalize(&pose, &batch.observed, &batch.prior_unit)?;
        let out = net.forward_train(&obs, &prior, &pose.size)?;
        let out = if step < first_grad {
            HeadOutputs { rot6d: out.rot6d.detach(), dt: out.dt.detach(), ds: out.ds.detach() }
        } else {
            out
        };
        let next = apply_update(&pose, &out, fx, fy)?;
        let l = step_loss(&next, &batch.target, &batch.prior_unit, loss)?;
        values.push(l.values()?);
        if step >= first_grad {
            total = Some(match total {
                None => l.total,
                Some(t) => (t + l.total)?,
            });
        }
        // Detaching here is the release's recipe; it also means each step's graph is
        // independent, so the summed loss back-propagates every step's own loss.
        pose = next.detach();
        poses.push(pose.clone());
    }
    let total = total.ok_or_else(|| candle_core::Error::Msg("zero refinement steps".into()))?;
    Ok((total, values, poses))
}

/// One optimisation step on `batch` with `steps` refinement steps, of which those
/// from index `first_grad` on are back-propagated: returns the per-step loss values.
#[allow(clippy::too_many_arguments)]
pub fn train_step<N: Network + ?Sized>(
    net: &N,
    opt: &mut AdamW,
    batch: &Batch,
    steps: usize,
    first_grad: usize,
    lr: f64,
    clip: Option<f64>,
    loss: impl Into<LossSpec>,
    fx: f64,
    fy: f64,
) -> candle_core::Result<Vec<LossValues>> {
    let (total, values, _) = unroll_from(net, batch, steps, first_grad, loss, fx, fy)?;
    let grads = total.backward()?;
    opt.step_clipped(&grads, lr, clip)?;
    Ok(values)
}

/// Draws a training batch for iteration `it`.
pub fn draw_batch(
    cfg: &TrainConfig,
    source: &dyn SampleSource,
    priors: &Priors,
    n: usize,
    it: u64,
    device: &Device,
) -> anyhow::Result<Batch> {
    let mut rng = iteration_rng(cfg.seed, it);
    let samples = (0..cfg.batch).map(|_| source.draw(&mut rng)).collect::<anyhow::Result<Vec<_>>>()?;
    Ok(make_batch(&samples, None, priors, n, &cfg.noise, &cfg.augment, &mut rng, device)?)
}

/// A fixed held-out set: samples with their initial poses, drawn once.
pub struct HeldOut {
    samples: Vec<Sample>,
    initial: Vec<PoseEstimate>,
    seed: u64,
}

impl HeldOut {
    /// A set of samples with their initial poses; `seed` fixes the ball sampling.
    pub fn new(pairs: Vec<(Sample, PoseEstimate)>, seed: u64) -> HeldOut {
        let (samples, initial) = pairs.into_iter().unzip();
        HeldOut { samples, initial, seed }
    }

    /// Samples in the set.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// Held-out accuracy after each refinement step (index 0: the initial poses).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalReport {
    /// Mean loss of each step (index i: after step i + 1).
    pub loss: Vec<LossValues>,
    /// Fraction within 5° and 2 cm, index 0 = initial.
    pub within_5deg_2cm: Vec<f64>,
    /// Mean rotation error (degrees; y-axis angle for symmetric samples).
    pub rot_deg: Vec<f64>,
    /// Mean translation error (cm).
    pub trans_cm: Vec<f64>,
    /// Mean relative size error (|s − s_gt| / |s_gt|).
    pub size_rel: Vec<f64>,
}

impl EvalReport {
    /// The model-selection score: the mean final-step total loss (lower is better).
    pub fn score(&self) -> f64 {
        self.loss.last().map(|l| l.total).unwrap_or(f64::INFINITY)
    }
}

/// Errors of an estimate against a sample's ground truth: (degrees, cm, relative size).
pub fn pose_errors(est: &PoseEstimate, gt: &PoseEstimate, symmetric: bool) -> (f64, f64, f64) {
    let deg = if symmetric {
        let c = est.rotation.column(1).dot(&gt.rotation.column(1)).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    } else {
        Rotation3::from_matrix_unchecked(est.rotation.transpose() * gt.rotation).angle().to_degrees()
    };
    let cm = (est.translation - gt.translation).norm() * 100.0;
    let size = (est.size - gt.size).norm() / gt.size.norm();
    (deg, cm, size)
}

/// Evaluates `net` on the held-out set (no augmentation) in chunks of `chunk`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate<N: Network + ?Sized>(
    net: &N,
    held: &HeldOut,
    priors: &Priors,
    steps: usize,
    chunk: usize,
    fx: f64,
    fy: f64,
    device: &Device,
) -> anyhow::Result<EvalReport> {
    let n = net.num_points();
    let k = held.len();
    let mut rep = EvalReport {
        loss: vec![LossValues::default(); steps],
        within_5deg_2cm: vec![0.0; steps + 1],
        rot_deg: vec![0.0; steps + 1],
        trans_cm: vec![0.0; steps + 1],
        size_rel: vec![0.0; steps + 1],
    };
    if k == 0 {
        return Ok(rep);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(held.seed ^ 0x5eed);
    let add = |rep: &mut EvalReport, i: usize, est: &PoseEstimate, s: &Sample| {
        let (deg, cm, size) = pose_errors(est, &s.gt, s.symmetric);
        rep.within_5deg_2cm[i] += f64::from(u8::from(deg <= 5.0 && cm <= 2.0)) / k as f64;
        rep.rot_deg[i] += deg / k as f64;
        rep.trans_cm[i] += cm / k as f64;
        rep.size_rel[i] += size / k as f64;
    };
    for start in (0..k).step_by(chunk.max(1)) {
        let end = (start + chunk.max(1)).min(k);
        let samples = &held.samples[start..end];
        let init = &held.initial[start..end];
        let batch = make_batch(samples, Some(init), priors, n, &InitNoise::release(), &Augment::none(), &mut rng, device)
            .map_err(|e: BatchError| anyhow::anyhow!(e))?;
        for (s, e) in samples.iter().zip(init) {
            add(&mut rep, 0, e, s);
        }
        // The release's loss whatever the run trains with, so held-out losses compare across runs.
        let (_, values, poses) = unroll(net, &batch, steps, RotLoss::Angular, fx, fy)?;
        let w = (end - start) as f64 / k as f64;
        for (i, (v, p)) in values.iter().zip(&poses).enumerate() {
            rep.loss[i].add_scaled(v, w);
            for (s, (r, t, sz)) in samples.iter().zip(p.to_nalgebra()?) {
                add(&mut rep, i + 1, &PoseEstimate { rotation: r, translation: t, size: sz }, s);
            }
        }
    }
    Ok(rep)
}

/// A network evaluated on its fast inference path (no gradients): for held-out
/// evaluation, where the differentiable path would only cost time.
pub struct Inference(pub crate::model::GeoRef);

impl Network for Inference {
    fn forward_train(&self, obs: &Tensor, prior: &Tensor, size: &Tensor) -> candle_core::Result<HeadOutputs> {
        self.0.forward(obs, prior, size)
    }

    fn num_points(&self) -> usize {
        self.0.config().num_points()
    }
}

impl Network for crate::model::GeoRef {
    fn forward_train(&self, obs: &Tensor, prior: &Tensor, size: &Tensor) -> candle_core::Result<HeadOutputs> {
        crate::model::GeoRef::forward_train(self, obs, prior, size)
    }

    fn num_points(&self) -> usize {
        self.config().num_points()
    }
}

#[cfg(test)]
mod tests {
    use super::OutputGains;

    #[test]
    fn runs_saved_before_the_rotation_factor_read_as_no_rotation_factor() {
        let old: OutputGains = serde_json::from_str(r#"{"xy": 50.0, "z": 0.2, "size": 0.2}"#).unwrap();
        assert_eq!(old, OutputGains { xy: 50.0, z: 0.2, size: 0.2, rot: 1.0 });
    }
}
