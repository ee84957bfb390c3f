//! `georef`: the command-line entry point. One subcommand per job; each lives in `cli/`.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod cli;

#[derive(Parser)]
#[command(name = "georef", version, about = "Online category-level pose refinement (GeoReF) for ROS 2")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Compare the refiner with a recorded reference (the parity fixture format).
    CheckParity(cli::check_parity::Args),
    /// Measure refinement latency per detection.
    Bench(cli::bench::Args),
    /// Refine every detection of a bag and write the results to another bag.
    Replay(cli::replay::Args),
    /// Score predictions with the NOCS metrics.
    Eval(cli::eval::Args),
    /// Render synthetic REAL275-like scenes into a replayable bag.
    Synth(cli::synth::Args),
    /// Train the network on synthetic views of the train instances.
    Train(cli::train::Args),
    /// Run the live ROS 2 node.
    Node(cli::node::Args),
    /// Publish a bag's messages to DDS with their recorded timing.
    Play(cli::play::Args),
    /// Record DDS topics into an MCAP bag.
    Record(cli::record::Args),
    /// Measure the live node's latency and frame rate through DDS.
    #[command(name = "bench-node")]
    BenchNode(cli::bench_node::Args),
    /// Convert REAL275 (NOCS layout + CATRE initial poses) into a replayable bag.
    #[command(name = "convert-real275")]
    ConvertReal275(cli::convert_real275::Args),
    /// Draw the metrics-over-iterations plot and before/after pictures.
    Plot(cli::plot::Args),
    /// Fit the refiner's step gains, alignment shares, the mug's twist margin and box growth on bags with ground truth.
    Calibrate(cli::calibrate::Args),
}

fn main() -> ExitCode {
    georef::memory::keep_freed_memory();
    // Held to the end: dropping it writes the repeat counts still pending.
    let _log = georef::ros::logging::init();
    let result = match Cli::parse().command {
        Command::CheckParity(a) => cli::check_parity::run(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Replay(a) => cli::replay::run(a),
        Command::Eval(a) => cli::eval::run(a),
        Command::Synth(a) => cli::synth::run(a),
        Command::Train(a) => cli::train::run(a),
        Command::Node(a) => cli::node::run(a),
        Command::Play(a) => cli::play::run(a),
        Command::Record(a) => cli::record::run(a),
        Command::BenchNode(a) => cli::bench_node::run(a),
        Command::ConvertReal275(a) => cli::convert_real275::run(a),
        Command::Plot(a) => cli::plot::run(a),
        Command::Calibrate(a) => cli::calibrate::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:?}");
            // 1: nothing useful was done; 3: done, from a damaged input (docs/bag-layout.md).
            if e.downcast_ref::<cli::InputDamaged>().is_some() {
                ExitCode::from(cli::EXIT_DAMAGED)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
