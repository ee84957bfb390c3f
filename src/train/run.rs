//! A whole training run: the loop with its progress bar, the JSON-lines log,
//! periodic held-out evaluation and checkpoints (`last/` to resume, `best/` to ship).

use super::checkpoint::{self, RunState};
use super::log::{self, LogRecord};
use super::loss::LossValues;
use super::optim::AdamW;
use super::trainer::{draw_batch, evaluate, iteration_rng, train_step, HeldOut, Network, SampleSource, StepSampling};
use rand::Rng;
use crate::priors::Priors;
use anyhow::Context;
use candle_core::Device;
use candle_nn::VarMap;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

/// How a run is driven (none of this changes what is learned).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The run directory: `log.jsonl`, `last/`, `best/`.
    pub out: PathBuf,
    /// Write a checkpoint (and evaluate) at least this often, in seconds of wall time…
    pub checkpoint_every_s: f64,
    /// …or every this many iterations, whichever comes first (0: time only).
    pub checkpoint_every_it: u64,
    /// Write a training log record every this many iterations.
    pub log_every: u64,
    /// Stop (with a checkpoint) after this much wall time in this invocation.
    pub max_wall_s: Option<f64>,
    /// Samples per held-out evaluation chunk.
    pub eval_chunk: usize,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// Also keep the weights of every checkpoint in `checkpoints/<iteration>/`, so the
    /// model to ship can be chosen afterwards on a validation set larger than the
    /// held-out one (which is small enough to evaluate at every checkpoint).
    pub keep_checkpoints: bool,
}

/// The checkpoint to resume from in a run directory.
pub fn last_dir(out: &std::path::Path) -> PathBuf {
    out.join("last")
}

/// The best checkpoint of a run directory.
pub fn best_dir(out: &std::path::Path) -> PathBuf {
    out.join("best")
}

/// Where [`RunOptions::keep_checkpoints`] keeps the weights of iteration `it`.
pub fn kept_dir(out: &std::path::Path, it: u64) -> PathBuf {
    out.join("checkpoints").join(it.to_string())
}

/// Trains `net` (whose variables are `varmap`) from `state` (fresh or resumed) until
/// `state.train.iterations` or the wall-time limit; returns the final state.
#[allow(clippy::too_many_arguments)]
pub fn run<N: Network, E: Network, C: serde::Serialize>(
    net: &N,
    eval_net: &dyn Fn() -> anyhow::Result<E>,
    varmap: &VarMap,
    model_config: &C,
    opt: &mut AdamW,
    mut state: RunState,
    source: &dyn SampleSource,
    held: &HeldOut,
    priors: &Priors,
    opts: &RunOptions,
    device: &Device,
) -> anyhow::Result<RunState> {
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let log_path = opts.out.join("log.jsonl");
    log::truncate_after(&log_path, state.iteration).with_context(|| format!("trimming {}", log_path.display()))?;
    let cfg = state.train.clone();
    let n = net.num_points();
    let bar = if opts.progress { ProgressBar::new(cfg.iterations) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(state.iteration);
    let started = Instant::now();
    let wall_before = state.wall_s;
    let mut last_ckpt = Instant::now();
    let mut last_ckpt_it = state.iteration;
    let mut window: Vec<LossValues> = Vec::new();
    let mut window_len = 0u64;

    let checkpoint = |state: &mut RunState, opt: &AdamW| -> anyhow::Result<()> {
        let report = evaluate(&eval_net()?, held, priors, cfg.steps, opts.eval_chunk, cfg.fx, cfg.fy, device)?;
        let score = report.score();
        let best = score < state.best_score;
        if best {
            state.best_score = score;
            state.best_iteration = state.iteration;
        }
        state.last_eval = Some(report.clone());
        checkpoint::save(&last_dir(&opts.out), varmap, model_config, Some(opt), state)?;
        if best {
            checkpoint::save(&best_dir(&opts.out), varmap, model_config, None, state)?;
        }
        if opts.keep_checkpoints {
            checkpoint::save(&kept_dir(&opts.out, state.iteration), varmap, model_config, None, state)?;
        }
        let final_acc = report.within_5deg_2cm.last().copied().unwrap_or(0.0);
        tracing::info!(
            iteration = state.iteration,
            held_out_loss = format!("{score:.4}"),
            held_out_5deg2cm = format!("{:.1} % (initial {:.1} %)", 100.0 * final_acc, 100.0 * report.within_5deg_2cm[0]),
            rot_deg = format!("{:.2} → {:.2}", report.rot_deg[0], report.rot_deg.last().copied().unwrap_or(0.0)),
            trans_cm = format!("{:.2} → {:.2}", report.trans_cm[0], report.trans_cm.last().copied().unwrap_or(0.0)),
            best,
            "checkpoint"
        );
        log::append(&log_path, &LogRecord::Eval { iteration: state.iteration, report, best })?;
        Ok(())
    };

    while state.iteration < cfg.iterations {
        let it = state.iteration;
        let steps = cfg.steps_at(it);
        let lr = cfg.schedule.lr(it);
        let batch = draw_batch(&cfg, source, priors, n, it, device)?;
        let first_grad = match cfg.step_sampling {
            StepSampling::All => 0,
            // A stream of its own, so the choice does not shift the batch's randomness.
            StepSampling::Tail => iteration_rng(cfg.seed ^ 0x57e9, it).random_range(0..steps),
        };
        let values = train_step(net, opt, &batch, steps, first_grad, lr, cfg.clip_grad, cfg.loss_spec(), cfg.fx, cfg.fy)?;
        drop(batch);
        if values.iter().any(|v| !v.total.is_finite()) {
            anyhow::bail!("the loss became non-finite at iteration {it}: {values:?}");
        }
        if window.len() != values.len() {
            window = vec![LossValues::default(); values.len()];
            window_len = 0;
        }
        for (w, v) in window.iter_mut().zip(&values) {
            w.add_scaled(v, 1.0);
        }
        window_len += 1;
        state.iteration += 1;
        state.wall_s = wall_before + started.elapsed().as_secs_f64();
        bar.set_position(state.iteration);
        let first = values.first().map(|v| v.total).unwrap_or(0.0);
        let lastv = values.last().copied().unwrap_or_default();
        bar.set_message(format!(
            "steps {steps} lr {lr:.1e} | loss step1 {first:.4} last {:.4} (pm {:.4} rot {:.4} t {:.4} s {:.4})",
            lastv.total,
            lastv.point,
            lastv.rot,
            lastv.trans_xy + lastv.trans_z,
            lastv.size
        ));
        if state.iteration.is_multiple_of(opts.log_every.max(1)) || state.iteration == cfg.iterations {
            let loss: Vec<LossValues> = window
                .iter()
                .map(|w| {
                    let mut m = LossValues::default();
                    m.add_scaled(w, 1.0 / window_len.max(1) as f64);
                    m
                })
                .collect();
            if !opts.progress {
                tracing::info!(
                    iteration = state.iteration,
                    steps,
                    lr = format!("{lr:.2e}"),
                    loss_first = format!("{:.4}", loss.first().map(|l| l.total).unwrap_or(0.0)),
                    loss_last = format!("{:.4}", loss.last().map(|l| l.total).unwrap_or(0.0)),
                    rss_mib = format!("{:.0}", log::rss_mib().unwrap_or(0.0)),
                    "train"
                );
            }
            log::append(
                &log_path,
                &LogRecord::Train { iteration: state.iteration, lr, steps, loss, wall_s: state.wall_s, rss_mib: log::rss_mib() },
            )?;
            window.iter_mut().for_each(|w| *w = LossValues::default());
            window_len = 0;
        }
        let due_time = last_ckpt.elapsed().as_secs_f64() >= opts.checkpoint_every_s;
        let due_it = opts.checkpoint_every_it > 0 && state.iteration - last_ckpt_it >= opts.checkpoint_every_it;
        let out_of_time = opts.max_wall_s.is_some_and(|m| started.elapsed().as_secs_f64() >= m);
        if due_time || due_it || out_of_time || state.iteration == cfg.iterations {
            bar.suspend(|| checkpoint(&mut state, opt))?;
            last_ckpt = Instant::now();
            last_ckpt_it = state.iteration;
        }
        if out_of_time {
            tracing::info!(iteration = state.iteration, "wall-time limit reached; stopping after the checkpoint");
            break;
        }
    }
    bar.finish_and_clear();
    Ok(state)
}
