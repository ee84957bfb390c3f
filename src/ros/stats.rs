//! Counters and latency percentiles behind `/diagnostics`.
//!
//! Every window is bounded (a fixed number of recent samples), so a node that runs
//! for days keeps flat memory.

use crate::status::StatusCode;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::hash::Hash;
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
    /// Input samples the node took from DDS (rejected ones included).
    pub samples_received: u64,
    /// Input samples published to the node that it never got: overwritten in a
    /// reader's keep-last history during a burst, or lost on a best-effort link
    /// (gaps in each publisher's sequence numbers, rejected samples not counted).
    pub samples_lost: u64,
    /// The longest time one input sample held up the intake (ms), since start.
    pub intake_max_ms: f64,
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

    /// The intake was busy for `took` with something other than a sample (expiry).
    pub fn intake_busy(&self, took: Duration) {
        self.with(|i| i.snap.intake_max_ms = i.snap.intake_max_ms.max(took.as_secs_f64() * 1e3));
    }

    /// One input sample was handled in `took`; `lost` samples of its topic were never
    /// delivered before it.
    pub fn sample(&self, took: Duration, lost: u64) {
        self.with(|i| {
            i.snap.samples_received += 1;
            i.snap.samples_lost += lost;
            i.snap.intake_max_ms = i.snap.intake_max_ms.max(took.as_secs_f64() * 1e3);
        });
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
            ("samples_received".to_string(), self.samples_received.to_string()),
            ("samples_lost".to_string(), self.samples_lost.to_string()),
            ("intake_max_ms".to_string(), format!("{:.2}", self.intake_max_ms)),
            ("detections_ok".to_string(), self.detections_ok.to_string()),
            ("failures".to_string(), self.failures_total().to_string()),
        ];
        for (name, n) in &self.failures {
            kv.push((format!("failures.{name}"), n.to_string()));
        }
        kv
    }
}

/// Publishers tracked per topic; beyond it the table starts over (a topic with this
/// many publishers coming and going loses at most one gap per publisher).
const MAX_PUBLISHERS: usize = 256;

/// Counts one topic's samples that a reader never delivered, from the gaps in each
/// publisher's sequence numbers. DDS numbers every sample of a writer 1, 2, 3, …; a
/// sample overwritten in the reader's keep-last history, or lost on a best-effort
/// link, leaves a gap. A sample that failed to decode also uses a number, so it is
/// taken off the next gap rather than counted twice.
#[derive(Debug)]
pub struct SequenceGaps<K> {
    last: HashMap<K, i64>,
    rejected: u64,
}

impl<K> Default for SequenceGaps<K> {
    fn default() -> Self {
        SequenceGaps { last: HashMap::new(), rejected: 0 }
    }
}

impl<K: Hash + Eq> SequenceGaps<K> {
    /// Notes a delivered sample; returns how many of that publisher's samples were lost
    /// since its previous one. A number that does not go up (a restarted writer) starts over.
    pub fn delivered(&mut self, publisher: K, sequence: i64) -> u64 {
        if self.last.len() >= MAX_PUBLISHERS && !self.last.contains_key(&publisher) {
            self.last.clear();
        }
        let gap = match self.last.insert(publisher, sequence) {
            Some(prev) if sequence > prev => (sequence - prev - 1) as u64,
            _ => 0,
        };
        let excused = gap.min(self.rejected);
        self.rejected -= excused;
        gap - excused
    }

    /// Notes a sample that could not be decoded (it used a sequence number).
    pub fn rejected(&mut self) {
        self.rejected += 1;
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

    #[test]
    fn sequence_gaps_count_losses_per_publisher_once() {
        let mut g = SequenceGaps::default();
        assert_eq!(g.delivered("a", 1), 0);
        assert_eq!(g.delivered("a", 2), 0);
        assert_eq!(g.delivered("b", 7), 0, "a new publisher starts wherever it is");
        assert_eq!(g.delivered("a", 6), 3);
        g.rejected();
        assert_eq!(g.delivered("b", 10), 1, "one of the two missing samples was rejected, not lost");
        assert_eq!(g.delivered("a", 3), 0, "a restarted writer");
        assert_eq!(g.delivered("a", 4), 0);
        let s = Stats::default();
        s.sample(Duration::from_millis(3), 0);
        s.sample(Duration::from_millis(120), 4);
        s.sample(Duration::from_millis(1), 0);
        let snap = s.snapshot();
        assert_eq!((snap.samples_received, snap.samples_lost), (3, 4));
        assert!((snap.intake_max_ms - 120.0).abs() < 1e-9);
        assert!(snap.key_values().iter().any(|(k, v)| k == "intake_max_ms" && v == "120.00"));
    }
}
