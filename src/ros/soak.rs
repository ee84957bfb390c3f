//! `georef bench-node --soak MINUTES`: runs `georef node` as a child process (default
//! log policy, as a user starts it) at a fixed frame rate for minutes and watches it
//! from outside: resident memory, threads and file descriptors from /proc, the lines
//! it writes to stderr, publish → `/georef/refined` latency, and its `/diagnostics`
//! counters. Fails when a resource keeps growing or the log exceeds its budget.
//!
//! The rate is absolute (`--rate HZ`) or relative to what the node sustains
//! (`--load X`: the sustained rate is first measured with two frames in flight, as in
//! [`crate::ros::bench`]), so "3× overload" means the same on any machine.

use crate::geometry::Camera;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::diagnostic_msgs::DiagnosticArray;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::Header;
use crate::ros::bench::{frame, rss_kib, ChildGuard, Rig};
use crate::ros::stats::percentile;
use anyhow::Context as _;
use rand::SeedableRng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The frame rate to drive the node at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SoakRate {
    /// Frames per second.
    Hz(f64),
    /// A multiple of the rate the node sustains (measured first).
    Load(f64),
}

/// What to run.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    /// Weights for the node.
    pub model: PathBuf,
    /// The node's params file (its frame policy, queue depth, …).
    pub params: PathBuf,
    /// Detections per frame.
    pub detections: usize,
    /// Points per detection cloud.
    pub points: usize,
    /// Refinement iterations.
    pub iterations: usize,
    /// How long to drive the node.
    pub duration: Duration,
    /// The frame rate.
    pub rate: SoakRate,
    /// How long to measure the sustained rate for [`SoakRate::Load`].
    pub calibrate: Duration,
    /// One report row per this much time.
    pub sample_every: Duration,
    /// Most lines the node may write after it matched (start-up lines excluded).
    pub log_budget: u64,
    /// Where the node's stderr goes.
    pub log: PathBuf,
}

/// The default log budget: a few lines of shutdown plus, per minute, the summaries of
/// two messages that keep repeating (one per [`crate::ros::logging::REPEAT_WINDOW`]).
pub fn default_log_budget(duration: Duration) -> u64 {
    10 + (12.0 * duration.as_secs_f64() / 60.0).ceil() as u64
}

/// One report row: the node's state at the end of an interval.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sample {
    /// Seconds since the load began.
    pub at_s: f64,
    /// Resident memory (KiB).
    pub rss_kib: u64,
    /// Threads of the node process.
    pub threads: u64,
    /// Open file descriptors of the node process.
    pub fds: u64,
    /// Lines the node has written to stderr, in all.
    pub log_lines: u64,
    /// Frames published in the interval.
    pub sent: u64,
    /// Refined frames received in the interval.
    pub received: u64,
    /// Publish → refined latency over the interval (ms): median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Largest.
    pub max_ms: f64,
    /// The node's `/diagnostics` counters at the end of the interval (totals), by key.
    pub diagnostics: BTreeMap<String, String>,
}

impl Sample {
    fn counter(&self, key: &str) -> String {
        self.diagnostics.get(key).cloned().unwrap_or_else(|| "-".into())
    }
}

/// The outcome.
#[derive(Debug, Clone, Default)]
pub struct SoakReport {
    /// The rate the node was driven at (frames/s).
    pub rate_hz: f64,
    /// The sustained rate measured for `--load` (frames/s).
    pub sustained_hz: Option<f64>,
    /// One row per interval.
    pub samples: Vec<Sample>,
    /// Lines the node wrote before it matched.
    pub startup_log_lines: u64,
    /// Lines the node wrote in all, shutdown included.
    pub final_log_lines: u64,
    /// The node's exit code after SIGTERM.
    pub exit_code: Option<i32>,
    /// Every check that failed (empty: passed).
    pub violations: Vec<String>,
}

/// Threads, file descriptors of a process (0 when unavailable).
fn threads_and_fds(pid: u32) -> (u64, u64) {
    let threads = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("Threads:")).and_then(|l| l.split_whitespace().nth(1)?.parse().ok()))
        .unwrap_or(0);
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).map(|d| d.count() as u64).unwrap_or(0);
    (threads, fds)
}

fn count_lines(path: &Path) -> u64 {
    std::fs::read(path).map(|b| b.iter().filter(|&&c| c == b'\n').count() as u64).unwrap_or(0)
}

/// The checks on a finished run: flat threads, descriptors and memory after the first
/// interval, the log budget, a clean exit.
pub fn check(report: &SoakReport, log_budget: u64) -> Vec<String> {
    let mut v = Vec::new();
    if let (Some(first), Some(last)) = (report.samples.first(), report.samples.last()) {
        if report.samples.len() >= 2 {
            if last.threads > first.threads + 2 {
                v.push(format!("threads grew from {} to {}", first.threads, last.threads));
            }
            if last.fds > first.fds + 8 {
                v.push(format!("file descriptors grew from {} to {}", first.fds, last.fds));
            }
            let allowed = first.rss_kib + (first.rss_kib / 4).max(16 * 1024);
            if last.rss_kib > allowed {
                v.push(format!("resident memory grew from {} KiB to {} KiB (allowed {allowed})", first.rss_kib, last.rss_kib));
            }
        }
    } else {
        v.push("no interval completed".into());
    }
    let written = report.final_log_lines.saturating_sub(report.startup_log_lines);
    if written > log_budget {
        v.push(format!("the node wrote {written} log lines after start-up (budget {log_budget})"));
    }
    if report.exit_code != Some(0) {
        v.push(format!("the node exited with {:?} after SIGTERM", report.exit_code));
    }
    v
}

/// The header and one line per sample, as printed.
pub fn table_header() -> String {
    "| t (s) | RSS (MiB) | threads | fds | log lines | sent | refined | p50 (ms) | p99 (ms) | max (ms) | paired | done | dropped | timed out | lost | intake max (ms) |\n\
     |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
        .to_string()
}

/// One table row.
pub fn table_row(s: &Sample) -> String {
    format!(
        "| {:.0} | {:.1} | {} | {} | {} | {} | {} | {:.0} | {:.0} | {:.0} | {} | {} | {} | {} | {} | {} |",
        s.at_s,
        s.rss_kib as f64 / 1024.0,
        s.threads,
        s.fds,
        s.log_lines,
        s.sent,
        s.received,
        s.p50_ms,
        s.p99_ms,
        s.max_ms,
        s.counter("frames_paired"),
        s.counter("frames_done"),
        s.counter("frames_dropped"),
        s.counter("frames_timed_out"),
        s.counter("samples_lost"),
        s.counter("intake_max_ms"),
    )
}

/// Sent frames by stamp, and what came back.
struct Flight {
    sent: BTreeMap<u64, Instant>,
    latencies_ms: Vec<f64>,
}

impl Flight {
    fn receive(&mut self, rig: &Rig) -> usize {
        let mut n = 0;
        while let Ok(Some((r, _))) = rig.refined.take() {
            let stamp = r.header.stamp.as_nanos();
            if let Some(t) = self.sent.remove(&stamp) {
                self.latencies_ms.push(t.elapsed().as_secs_f64() * 1e3);
                n += 1;
            }
            // Frames sent before a refined one and still unanswered were dropped: forget
            // them, so the map stays as small as the node's queue.
            self.sent = self.sent.split_off(&stamp);
        }
        n
    }
}

/// Drains the node's `/diagnostics` into `into` (key → value; newer messages win).
pub(crate) fn latest_diagnostics(rig: &Rig, into: &mut BTreeMap<String, String>) {
    while let Ok(Some((d, _))) = rig.diagnostics.take() {
        let d: DiagnosticArray = d;
        for s in d.status {
            for kv in s.values {
                into.insert(kv.key, kv.value);
            }
        }
    }
}

/// Runs the soak; prints each row as it completes. Returns the report whatever the
/// checks say (see [`SoakReport::violations`]).
pub fn soak(opts: &SoakOptions) -> anyhow::Result<SoakReport> {
    anyhow::ensure!(opts.detections >= 1 && opts.points >= 1, "need at least 1 detection and 1 point");
    anyhow::ensure!(!opts.sample_every.is_zero() && !opts.duration.is_zero(), "the duration and the interval must be positive");
    let exe = std::env::current_exe().context("locating the georef binary")?;
    let log = std::fs::File::create(&opts.log).with_context(|| format!("creating {}", opts.log.display()))?;
    let child = Command::new(exe)
        .arg("node")
        .arg("--params")
        .arg(&opts.params)
        .args(["--ros-args", "-p"])
        .arg(format!("model_path:={}", opts.model.display()))
        .args(["-p", &format!("iterations:={}", opts.iterations)])
        .args(["-p", &format!("max_batch:={}", opts.detections)])
        .args(["-p", "diagnostics_period:=1.0"])
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("starting georef node")?;
    let mut child = ChildGuard(child);
    let pid = child.0.id();
    let rig = Rig::new()?;
    rig.wait_matched(&mut child, Duration::from_secs(60))?;
    std::thread::sleep(Duration::from_millis(300));
    let mut report = SoakReport { startup_log_lines: count_lines(&opts.log), ..SoakReport::default() };
    rig.info.publish(CameraInfo::from_camera(Header { stamp: Time { sec: 1, nanosec: 0 }, frame_id: "camera".into() }, &Camera::REAL275))?;
    std::thread::sleep(Duration::from_millis(200));

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut next_stamp = 10u64 * 1_000_000_000;
    let mut flight = Flight { sent: BTreeMap::new(), latencies_ms: Vec::new() };
    let mut send = |flight: &mut Flight, rng: &mut rand_chacha::ChaCha8Rng| -> anyhow::Result<()> {
        next_stamp += 1_000_000;
        let (c, d) = frame(Time::from_nanos(next_stamp), opts.detections, opts.points, rng, false, true);
        flight.sent.insert(next_stamp, Instant::now());
        rig.clouds.publish(c)?;
        rig.dets.publish(d)?;
        Ok(())
    };

    report.rate_hz = match opts.rate {
        SoakRate::Hz(hz) => hz,
        SoakRate::Load(factor) => {
            // Two frames in flight: the node is never idle and never drops.
            send(&mut flight, &mut rng)?;
            send(&mut flight, &mut rng)?;
            let t0 = Instant::now();
            let mut done = 0usize;
            while t0.elapsed() < opts.calibrate {
                let n = flight.receive(&rig);
                for _ in 0..n {
                    send(&mut flight, &mut rng)?;
                }
                done += n;
                std::thread::sleep(Duration::from_millis(1));
                anyhow::ensure!(t0.elapsed() < opts.calibrate + Duration::from_secs(30), "no refined frames while calibrating");
            }
            let sustained = done as f64 / t0.elapsed().as_secs_f64();
            anyhow::ensure!(done >= 2, "only {done} frames refined in {:?} of calibration", opts.calibrate);
            report.sustained_hz = Some(sustained);
            factor * sustained
        }
    };
    anyhow::ensure!(report.rate_hz.is_finite() && report.rate_hz > 0.0, "the rate must be positive");
    // Let the calibration frames drain so that the first interval starts clean.
    std::thread::sleep(Duration::from_millis(500));
    flight.receive(&rig);
    flight.latencies_ms.clear();
    println!(
        "driving georef node (pid {pid}) at {:.2} frames/s{} for {:.0} s; log {}",
        report.rate_hz,
        report.sustained_hz.map(|s| format!(" (sustained {s:.2} frames/s)")).unwrap_or_default(),
        opts.duration.as_secs_f64(),
        opts.log.display()
    );
    println!("{}", table_header());

    let period = Duration::from_secs_f64(1.0 / report.rate_hz);
    let start = Instant::now();
    let mut next_send = start;
    let mut next_sample = start + opts.sample_every;
    let mut diagnostics = BTreeMap::new();
    let (mut sent, mut received) = (0u64, 0u64);
    // Until the duration is over and the row due at its end (when it is a multiple of
    // the interval) is printed: 30 minutes at 60 s give 30 rows.
    while start.elapsed() < opts.duration || next_sample <= start + opts.duration {
        let now = Instant::now();
        if now >= next_send {
            send(&mut flight, &mut rng)?;
            sent += 1;
            next_send += period;
            // Behind by more than a second (the machine stalled): do not burst to catch up.
            if next_send + Duration::from_secs(1) < now {
                next_send = now;
            }
        }
        received += flight.receive(&rig) as u64;
        latest_diagnostics(&rig, &mut diagnostics);
        if now >= next_sample {
            if let Ok(Some(status)) = child.0.try_wait() {
                anyhow::bail!("the node exited ({status}) during the soak; see {}", opts.log.display());
            }
            let (threads, fds) = threads_and_fds(pid);
            let lat = std::mem::take(&mut flight.latencies_ms);
            let s = Sample {
                at_s: start.elapsed().as_secs_f64(),
                rss_kib: rss_kib(pid),
                threads,
                fds,
                log_lines: count_lines(&opts.log),
                sent: std::mem::take(&mut sent),
                received: std::mem::take(&mut received),
                p50_ms: percentile(&lat, 0.5),
                p99_ms: percentile(&lat, 0.99),
                max_ms: lat.iter().copied().fold(0.0, f64::max),
                diagnostics: diagnostics.clone(),
            };
            println!("{}", table_row(&s));
            report.samples.push(s);
            next_sample += opts.sample_every;
        }
        let wait = next_send.min(next_sample).saturating_duration_since(Instant::now());
        std::thread::sleep(wait.min(Duration::from_millis(2)));
    }
    // Let the node publish one more diagnostics message with the final counts.
    std::thread::sleep(Duration::from_millis(1500));
    latest_diagnostics(&rig, &mut diagnostics);
    if let Some(last) = report.samples.last_mut() {
        last.diagnostics = diagnostics;
    }
    let _ = Command::new("kill").args(["-TERM", &pid.to_string()]).status();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(5) {
        if let Ok(Some(status)) = child.0.try_wait() {
            report.exit_code = status.code();
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(child);
    report.final_log_lines = count_lines(&opts.log);
    report.violations = check(&report, opts.log_budget);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(rss_kib: u64, threads: u64, fds: u64) -> Sample {
        Sample { rss_kib, threads, fds, ..Sample::default() }
    }

    #[test]
    fn flat_resources_and_a_small_log_pass_growth_and_chatter_fail() {
        let mut r = SoakReport {
            samples: vec![sample(60_000, 8, 120), sample(61_000, 8, 121), sample(62_000, 9, 120)],
            startup_log_lines: 6,
            final_log_lines: 30,
            exit_code: Some(0),
            ..SoakReport::default()
        };
        assert!(check(&r, 40).is_empty(), "{:?}", check(&r, 40));
        assert_eq!(check(&r, 20).len(), 1, "24 lines over a budget of 20");
        r.samples.push(sample(120_000, 12, 200));
        let v = check(&r, 40);
        assert_eq!(v.len(), 3, "{v:?}");
        assert!(v[0].contains("threads") && v[1].contains("descriptors") && v[2].contains("memory"), "{v:?}");
        r.exit_code = None;
        assert_eq!(check(&r, 40).len(), 4);
        assert_eq!(default_log_budget(Duration::from_secs(300)), 70);
    }
}
