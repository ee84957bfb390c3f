//! One module per subcommand: its clap `Args` and its `run`.

pub mod check_parity;
pub mod bench;
pub mod replay;
pub mod eval;
pub mod synth;
pub mod train;
pub mod node;
pub mod play;
pub mod record;
pub mod bench_node;
pub mod convert_real275;
pub mod plot;
