//! Counters and latency percentiles behind `/diagnostics`.
//!
//! Every window is bounded (a fixed number of recent samples), so a node that runs
//! for days keeps flat memory.

use crate::status::StatusCode;
use std::collections::{BTreeMap, VecDeque};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Recent latencies kept for the percentiles.
const LATENCY_WINDOW: usize = 1000;
/// Completions kept for the frame rate (over at most this many seconds).
const RATE_WINDOW: Duration = Duration::from_secs(5);

/// A point-in-time copy of the statistics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    /// Frames paired and handed to the worker (or dropped before it).
    pub frames_paired: u64,
    /// Frames refined and published.
    pub frames_done: u64,
    /// Frames dropped under overload (policy `latest`).
    pub frames_dropped: u64,
    /// Partial frames that timed out.
    pub frames_timed_out: u64,
    /// Detections refined successfully.
    pub detections_ok: u64,
    /// Detections that got a failure status, by status name (drops and timeouts included).
    pub failures: BTreeMap<&'static str, u64>,
    /// Messages that could not be used at all (undecodable, no stamp).
    pub messages_rejected: u64,
    /// Frames waiting for the worker now.
    pub queue_depth: usize,
    /// Frames published per second over the last few seconds.
    pub rate_hz: f64,
    /// Median and 99th percentile of first-message-received → outputs-published (ms).
    pub latency_p50_ms: f64,
    /// See `latency_p50_ms`.
    pub latency_p99_ms: f64,
    /// Largest latency in the window (ms).
    pub latency_max_ms: f64,
}

#[derive(Default)]
struct Inner {
    snap: Snapshot,
    latencies_ms: VecDeque<f64>,
    completions: VecDeque<Instant>,
}

/// Thread-safe statistics shared by the intake, the worker and the diagnostics task.
#[derive(Default)]
pub struct Stats {
    inner: Mutex<Inner>,
}

/// The `q`-quantile (0..1) of `v` by nearest rank; 0 when empty.
pub fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let rank = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len());
    s[rank - 1]
}

impl Stats {
    fn with<R>(&self, f: impl FnOnce(&mut Inner) -> R) -> R {
        // A poisoned lock only means another thread panicked mid-update; counters stay usable.
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut g)
    }

    /// A frame was paired.
    pub fn frame_paired(&self) {
        self.with(|i| i.snap.frames_paired += 1);
    }

    /// A frame was dropped (its detections are counted by [`Stats::outcome`]).
    pub fn frame_dropped(&self) {
        self.with(|i| i.snap.frames_dropped += 1);
    }

    /// A partial frame timed out.
    pub fn frame_timed_out(&self) {
        self.with(|i| i.snap.frames_timed_out += 1);
    }

    /// A message was unusable.
    pub fn message_rejected(&self) {
        self.with(|i| i.snap.messages_rejected += 1);
    }

    /// Counts one per-detection outcome.
    pub fn outcome(&self, code: StatusCode) {
        self.with(|i| {
            if code == StatusCode::Ok {
                i.snap.detections_ok += 1;
            } else {
                *i.snap.failures.entry(code.name()).or_default() += 1;
            }
        });
    }

    /// A frame's outputs were published `latency` after its first message arrived.
    pub fn frame_done(&self, latency: Duration) {
        let now = Instant::now();
        self.with(|i| {
            i.snap.frames_done += 1;
            if i.latencies_ms.len() == LATENCY_WINDOW {
                i.latencies_ms.pop_front();
            }
            i.latencies_ms.push_back(latency.as_secs_f64() * 1e3);
            i.completions.push_back(now);
            while i.completions.front().is_some_and(|t| now.duration_since(*t) > RATE_WINDOW) {
                i.completions.pop_front();
            }
        });
    }

    /// Records the current queue length.
    pub fn set_queue_depth(&self, depth: usize) {
        self.with(|i| i.snap.queue_depth = depth);
    }

    /// A copy of everything, with the percentiles and the rate computed now.
    pub fn snapshot(&self) -> Snapshot {
        let now = Instant::now();
        self.with(|i| {
            while i.completions.front().is_some_and(|t| now.duration_since(*t) > RATE_WINDOW) {
                i.completions.pop_front();
            }
            let mut s = i.snap.clone();
            let lat: Vec<f64> = i.latencies_ms.iter().copied().collect();
            s.latency_p50_ms = percentile(&lat, 0.5);
            s.latency_p99_ms = percentile(&lat, 0.99);
            s.latency_max_ms = lat.iter().copied().fold(0.0, f64::max);
            s.rate_hz = match (i.completions.front(), i.completions.len()) {
                (Some(first), n) if n >= 2 => {
                    let span = now.duration_since(*first).as_secs_f64().max(1e-3);
                    (n - 1) as f64 / span
                }
                _ => 0.0,
            };
            s
        })
    }
}

impl Snapshot {
    /// Total failure statuses.
    pub fn failures_total(&self) -> u64 {
        self.failures.values().sum()
    }

    /// The key/value pairs of the diagnostic status, in a stable order.
    pub fn key_values(&self) -> Vec<(String, String)> {
        let mut kv = vec![
            ("rate_hz".to_string(), format!("{:.2}", self.rate_hz)),
            ("latency_p50_ms".to_string(), format!("{:.2}", self.latency_p50_ms)),
            ("latency_p99_ms".to_string(), format!("{:.2}", self.latency_p99_ms)),
            ("latency_max_ms".to_string(), format!("{:.2}", self.latency_max_ms)),
            ("queue_depth".to_string(), self.queue_depth.to_string()),
            ("frames_paired".to_string(), self.frames_paired.to_string()),
            ("frames_done".to_string(), self.frames_done.to_string()),
            ("frames_dropped".to_string(), self.frames_dropped.to_string()),
            ("frames_timed_out".to_string(), self.frames_timed_out.to_string()),
            ("messages_rejected".to_string(), self.messages_rejected.to_string()),
            ("detections_ok".to_string(), self.detections_ok.to_string()),
            ("failures".to_string(), self.failures_total().to_string()),
        ];
        for (name, n) in &self.failures {
            kv.push((format!("failures.{name}"), n.to_string()));
        }
        kv
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert_eq!(percentile(&[], 0.5), 0.0);
        assert_eq!(percentile(&[7.0], 0.99), 7.0);
    }

    #[test]
    fn counts_and_bounded_windows() {
        let s = Stats::default();
        for i in 0..(LATENCY_WINDOW + 10) {
            s.frame_done(Duration::from_millis(if i < 10 { 1000 } else { 2 }));
        }
        s.outcome(StatusCode::Ok);
        s.outcome(StatusCode::UnknownClass);
        s.frame_dropped();
        for _ in 0..3 {
            s.outcome(StatusCode::Dropped);
        }
        let snap = s.snapshot();
        assert_eq!(snap.frames_done as usize, LATENCY_WINDOW + 10);
        // The first ten (slow) samples have left the window.
        assert!((snap.latency_max_ms - 2.0).abs() < 1e-9);
        assert_eq!(snap.detections_ok, 1);
        assert_eq!(snap.failures["unknown_class"], 1);
        assert_eq!(snap.failures["dropped"], 3);
        assert_eq!(snap.failures_total(), 4);
        assert!(snap.rate_hz > 0.0);
        assert!(snap.key_values().iter().any(|(k, v)| k == "frames_dropped" && v == "1"));
    }
}
