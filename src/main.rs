//! `georef`: the command-line entry point. One subcommand per job; each lives in `cli/`.

use clap::{Parser, Subcommand};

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
}

fn main() -> anyhow::Result<()> {
    georef::memory::keep_freed_memory();
    use tracing_subscriber::prelude::*;
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_filter(
                tracing_subscriber::EnvFilter::try_from_default_env()
                    .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
            ),
        )
        // Inert until the node starts; then its INFO and above also go to /rosout.
        .with(georef::ros::rosout::layer())
        .init();
    match Cli::parse().command {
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
    }
}
