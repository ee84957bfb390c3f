//! One module per subcommand: its clap `Args` and its `run`.

pub mod check_parity;
pub mod bench;
pub mod calibrate;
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

/// The exit status of a command that finished on a damaged input: the output was
/// written (or the metrics computed) from everything that could be read.
pub const EXIT_DAMAGED: u8 = 3;

/// Returned by a command that did its work but met damage in its input, so that the
/// process exits with [`EXIT_DAMAGED`] instead of 0 or 1.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InputDamaged(pub String);
