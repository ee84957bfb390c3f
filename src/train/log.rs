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

/// Drops the records past `iteration` (written after the checkpoint a run resumes from,
/// and about to be written again), so a resumed run's log reads as one run. Unparsable
/// lines go too. Rewritten through a temporary file and a rename.
pub fn truncate_after(path: &Path, iteration: u64) -> std::io::Result<()> {
    let records = match read(path) {
        Ok(r) => r,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    let tmp = path.with_extension("jsonl.tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        for r in records.iter().filter(|r| r.iteration() <= iteration) {
            writeln!(f, "{}", serde_json::to_string(r).map_err(std::io::Error::other)?)?;
        }
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

impl LogRecord {
    /// The iteration the record belongs to.
    pub fn iteration(&self) -> u64 {
        match self {
            LogRecord::Train { iteration, .. } | LogRecord::Eval { iteration, .. } => *iteration,
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resume_drops_the_records_past_its_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        let rec = |iteration| LogRecord::Train { iteration, lr: 1e-3, steps: 1, loss: vec![], wall_s: 0.0, rss_mib: None };
        for it in [10, 20, 30, 40] {
            append(&path, &rec(it)).unwrap();
        }
        std::fs::OpenOptions::new().append(true).open(&path).unwrap().write_all(b"{\"kind\":\"tra").unwrap();
        truncate_after(&path, 20).unwrap();
        let its: Vec<u64> = read(&path).unwrap().iter().map(LogRecord::iteration).collect();
        assert_eq!(its, vec![10, 20]);
        truncate_after(&dir.path().join("absent.jsonl"), 5).unwrap();
    }
}
