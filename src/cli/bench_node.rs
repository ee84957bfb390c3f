//! `georef bench-node`: end-to-end DDS latency and sustainable frame rate of the node.

use georef::ros::bench::{bench, BenchOptions};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `georef bench-node`.
#[derive(clap::Args)]
#[command(after_help = "Run it in a private network namespace to keep DDS off the host network:\n  \
    tests/netns.sh georef bench-node --model config/models/georef.safetensors")]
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
}

/// Runs the benchmark and prints the numbers.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.duration.is_finite() && args.duration > 0.0, "--duration must be positive");
    let r = bench(&BenchOptions {
        model: args.model.clone(),
        detections: args.detections,
        points: args.points,
        frames: args.frames,
        duration: Duration::from_secs_f64(args.duration),
        iterations: args.iterations,
    })?;
    println!(
        "georef node, {} detections/frame, {} points each, {} iterations, model {}",
        args.detections,
        args.points,
        args.iterations,
        args.model.display()
    );
    println!("latency (1 frame in flight, {} frames): p50 {:.1} ms, p99 {:.1} ms", args.frames, r.latency_p50_ms, r.latency_p99_ms);
    println!(
        "sustained (2 in flight, {:.0} s): {:.2} frames/s, latency p50 {:.1} ms, p99 {:.1} ms",
        args.duration, r.sustained_hz, r.loaded_p50_ms, r.loaded_p99_ms
    );
    println!("node resident memory: {} KiB at the start of the loaded phase, {} KiB at its end", r.rss_kib.0, r.rss_kib.1);
    // The same batch through the refiner alone, after the node has exited: what the node
    // adds is the difference of the medians.
    let model = super::bench::median(super::bench::model_call_ms(&args.model, args.detections, args.points, args.iterations, args.frames)?);
    println!("model alone (same batch and iterations, {} calls): p50 {model:.1} ms; the node adds {:.1} ms at p50", args.frames, r.latency_p50_ms - model);
    Ok(())
}
