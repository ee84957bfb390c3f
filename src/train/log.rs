//! The training log: one JSON object per line (`log.jsonl` beside the checkpoints),
//! appended as the run goes, read back for the loss-curve plot.

use super::loss::LossValues;
use super::trainer::EvalReport;
use std::io::Write;
use std::path::Path;

/// One line of the log.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum LogRecord {
    /// Training losses averaged over the iterations since the previous record.
    Train {
        /// The iteration reached.
        iteration: u64,
        /// The learning rate at that iteration.
        lr: f64,
        /// Refinement steps trained then.
        steps: usize,
        /// Mean loss of each step.
        loss: Vec<LossValues>,
        /// Wall time of the run so far (seconds).
        wall_s: f64,
        /// Resident memory of the process (MiB), where the OS tells it: flat over a
        /// run when no graph outlives its iteration.
        #[serde(default)]
        rss_mib: Option<f64>,
    },
    /// A held-out evaluation.
    Eval {
        /// The iteration it was run at.
        iteration: u64,
        /// The result.
        report: EvalReport,
        /// Whether it was the best so far (and saved as such).
        best: bool,
    },
}

/// Appends one record to `path`.
pub fn append(path: &Path, record: &LogRecord) -> std::io::Result<()> {
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
    let line = serde_json::to_string(record).map_err(std::io::Error::other)?;
    writeln!(f, "{line}")
}

/// Reads a log; a line that does not parse (a run killed mid-write) is skipped.
pub fn read(path: &Path) -> std::io::Result<Vec<LogRecord>> {
    let text = std::fs::read_to_string(path)?;
    Ok(text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect())
}

/// The resident memory of this process in MiB (Linux `/proc/self/statm`; `None` elsewhere).
pub fn rss_mib() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: f64 = text.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096.0 / (1024.0 * 1024.0))
}
