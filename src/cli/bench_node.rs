//! `georef bench-node`: end-to-end DDS latency and sustainable frame rate of the node,
//! or (`--soak MINUTES`) a long run at a fixed rate that checks flat resources and a
//! small log.

use anyhow::Context as _;
use georef::ros::bench::{bench, BenchOptions};
use georef::ros::soak::{default_log_budget, soak, SoakOptions, SoakRate};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `georef bench-node`.
#[derive(clap::Args)]
#[command(after_help = "Run it in a private network namespace to keep DDS off the host network:\n  \
    tests/netns.sh georef bench-node --model config/models/georef.safetensors\n  \
    tests/netns.sh georef bench-node --soak 30 --load 3     # 30 minutes at 3x what the node sustains")]
pub struct Args {
    /// Weights for the node.
    #[arg(long, default_value = "config/models/georef.safetensors")]
    model: PathBuf,
    /// Detections per frame.
    #[arg(long, default_value_t = 5)]
    detections: usize,
    /// Points per detection cloud.
    #[arg(long, default_value_t = 1000)]
    points: usize,
    /// Frames timed one at a time.
    #[arg(long, default_value_t = 50)]
    frames: usize,
    /// Seconds with two frames in flight.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Refinement iterations.
    #[arg(long, default_value_t = 4)]
    iterations: usize,
    /// Soak instead: drive the node for this many minutes at `--rate` or `--load`.
    #[arg(long, value_name = "MINUTES")]
    soak: Option<f64>,
    /// Soak: frames per second.
    #[arg(long, conflicts_with = "load")]
    rate: Option<f64>,
    /// Soak: a multiple of the rate the node sustains (measured first), e.g. 3 or 0.5.
    #[arg(long, default_value_t = 3.0)]
    load: f64,
    /// Soak: seconds spent measuring the sustained rate for `--load`.
    #[arg(long, default_value_t = 10.0)]
    calibrate: f64,
    /// Soak: seconds per report row.
    #[arg(long, default_value_t = 60.0)]
    sample_every: f64,
    /// Soak: most log lines the node may write after start-up [default: 10 + 12 per minute].
    #[arg(long)]
    log_budget: Option<u64>,
    /// Soak: the node's params file.
    #[arg(long, default_value = "config/georef.yaml")]
    params: PathBuf,
    /// Soak: where the node's log goes [default: georef-soak-<pid>.log in the temp dir].
    #[arg(long)]
    log: Option<PathBuf>,
    /// Tracking mode: stable ids, detections on every N-th frame only (`--detect-every`),
    /// the node tracks the rest.
    #[arg(long)]
    tracking: bool,
    /// With --tracking: frames per detection.
    #[arg(long, default_value_t = 10, requires = "tracking")]
    detect_every: u64,
}

fn positive(name: &str, x: f64) -> anyhow::Result<Duration> {
    anyhow::ensure!(x.is_finite() && x > 0.0, "{name} must be positive");
    Ok(Duration::from_secs_f64(x))
}

fn run_soak(args: &Args, minutes: f64) -> anyhow::Result<()> {
    let duration = positive("--soak", minutes * 60.0)?;
    let rate = match args.rate {
        Some(hz) => {
            positive("--rate", hz)?;
            SoakRate::Hz(hz)
        }
        None => {
            positive("--load", args.load)?;
            SoakRate::Load(args.load)
        }
    };
    let log_budget = args.log_budget.unwrap_or_else(|| default_log_budget(duration));
    let log = args.log.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("georef-soak-{}.log", std::process::id())));
    let r = soak(&SoakOptions {
        model: args.model.clone(),
        params: args.params.clone(),
        detections: args.detections,
        points: args.points,
        iterations: args.iterations,
        duration,
        rate,
        calibrate: positive("--calibrate", args.calibrate)?,
        sample_every: positive("--sample-every", args.sample_every)?,
        log_budget,
        log: log.clone(),
    })
    .context("soak")?;
    println!(
        "log: {} lines at start-up, {} after (budget {log_budget}); node exit code {:?}",
        r.startup_log_lines,
        r.final_log_lines.saturating_sub(r.startup_log_lines),
        r.exit_code
    );
    if !r.violations.is_empty() {
        anyhow::bail!("soak failed ({}):\n  {}", log.display(), r.violations.join("\n  "));
    }
    println!("soak passed: threads, descriptors and memory flat; log within budget");
    Ok(())
}

/// Runs the benchmark and prints the numbers.
pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(minutes) = args.soak {
        return run_soak(&args, minutes);
    }
    anyhow::ensure!(args.duration.is_finite() && args.duration > 0.0, "--duration must be positive");
    let opts = BenchOptions {
        model: args.model.clone(),
        detections: args.detections,
        points: args.points,
        frames: args.frames,
        duration: Duration::from_secs_f64(args.duration),
        iterations: args.iterations,
        track_detect_every: args.tracking.then_some(args.detect_every.max(1)),
    };
    // The baseline alternates with the node frame by frame (see `bench`); tracked frames
    // run one step and detection frames `iterations`, so tracking has no single baseline.
    let mut baseline = if args.tracking {
        None
    } else {
        let model = super::bench::ModelAlone::load(&args.model, args.iterations)?;
        let inputs = georef::ros::bench::latency_phase_inputs(&opts)?;
        if let Some(first) = inputs.first() {
            model.time_ms(first); // warm-up
        }
        Some(move |i: usize| model.time_ms(&inputs[i]))
    };
    let r = bench(&opts, baseline.as_mut().map(|f| f as &mut dyn FnMut(usize) -> f64))?;
    println!(
        "georef node, {} detections/frame, {} points each, {} iterations, model {}{}",
        args.detections,
        args.points,
        args.iterations,
        args.model.display(),
        if args.tracking { format!(", tracking (a detection every {} frames)", args.detect_every) } else { String::new() }
    );
    println!("latency (1 frame in flight, {} frames): p50 {:.1} ms, p99 {:.1} ms", args.frames, r.latency_p50_ms, r.latency_p99_ms);
    println!(
        "sustained (2 in flight, {:.0} s): {:.2} frames/s, latency p50 {:.1} ms, p99 {:.1} ms",
        args.duration, r.sustained_hz, r.loaded_p50_ms, r.loaded_p99_ms
    );
    println!("node resident memory: {} KiB at the start of the loaded phase, {} KiB at its end", r.rss_kib.0, r.rss_kib.1);
    if args.tracking {
        // Tracked frames run one step, detection frames `iterations`: no single model
        // call is the same work, so there is nothing to subtract.
        println!("(tracking: frames without detection refine with one step; run without --tracking for what the node adds)");
        return Ok(());
    }
    let (Some(model), Some(excess)) = (r.model_alone_p50_ms, r.paired_excess_p50_ms) else { return Ok(()) };
    println!(
        "model alone (the same frames, each right after the node's turn, {} calls): p50 {model:.1} ms; the node adds {excess:.1} ms at p50 (median of the per-frame differences)",
        args.frames
    );
    if let Some(inside) = r.in_node_p50_ms {
        println!(
            "  inside the node (first message in → outputs published, its /diagnostics): p50 {inside:.1} ms, {:.1} ms over the model's p50; transport both ways and the client: {:.1} ms",
            inside - model,
            r.latency_p50_ms - inside
        );
    }
    Ok(())
}
