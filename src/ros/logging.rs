//! The log policy of every `georef` command: georef's own lines at INFO, dependency
//! chatter (RustDDS, ros2-client, mio, …) only from ERROR unless `RUST_LOG` asks for
//! more, and identical lines rate-limited with a count, so that a node running all
//! day under overload writes a few lines a minute instead of megabytes.
//!
//! A line is "identical" when its level, target, message and fields are all equal
//! (except a field named `detail`, for the specifics of a recurring problem): lines
//! that differ in any other field (a training step's loss, a file name) are never
//! merged. The first occurrence is written at once; repeats within
//! [`REPEAT_WINDOW`] are counted and reported once at the end of the window as
//! "`…` repeated N times in the last 10 s". While a line keeps repeating only that
//! summary is written, one per window; after a quiet window the line is written
//! again at its next occurrence.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};
use tracing_subscriber::prelude::*;
use tracing_subscriber::EnvFilter;

/// The filter when `RUST_LOG` is unset: georef at INFO, everything else from ERROR.
pub const DEFAULT_FILTER: &str = "error,georef=info";

/// How long repeats of one line are counted before their summary is written.
pub const REPEAT_WINDOW: Duration = Duration::from_secs(10);

/// The target of the summaries (never rate-limited themselves).
const SUMMARY_TARGET: &str = "georef::log";

/// Distinct lines tracked at once; beyond it new lines are counted together.
const MAX_TRACKED: usize = 512;

/// Longest part of a line used to tell lines apart (and quoted in its summary).
const MAX_KEY_CHARS: usize = 300;

#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct Key {
    level: Level,
    target: String,
    text: String,
}

#[derive(Debug)]
struct Entry {
    window_start: Instant,
    suppressed: u64,
}

#[derive(Debug, Default)]
struct State {
    entries: HashMap<Key, Entry>,
    /// Lines suppressed because `entries` was full, by level, since the last flush.
    overflow: HashMap<Level, u64>,
    overflow_since: Option<Instant>,
}

/// One summary line to write.
#[derive(Debug, Clone, PartialEq)]
struct Summary {
    level: Level,
    text: String,
}

/// The rate-limiting layer. Clones share their state, so the flusher and the
/// subscriber see the same counts.
#[derive(Debug, Clone)]
pub struct RateLimit {
    window: Duration,
    state: Arc<Mutex<State>>,
}

/// Collects a line's message and fields; `log` records carry their real target in
/// the `log.target` field.
#[derive(Default)]
struct LineText {
    target: Option<String>,
    text: String,
}

impl Visit for LineText {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        match field.name() {
            "log.target" => self.target = Some(format!("{value:?}")),
            // `detail` is written but not compared: lines that differ only in it repeat.
            "log.module_path" | "log.file" | "log.line" | "detail" => {}
            "message" => {
                let _ = write!(self.text, "{value:?}");
            }
            name => {
                let _ = write!(self.text, " {name}={value:?}");
            }
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "log.target" {
            self.target = Some(value.to_string());
        } else {
            self.record_debug(field, &value);
        }
    }
}

impl RateLimit {
    /// A limiter summarising repeats every `window`.
    pub fn new(window: Duration) -> RateLimit {
        RateLimit { window, state: Arc::new(Mutex::new(State::default())) }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic while counting cannot leave the counts inconsistent enough to matter.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Whether a line is written now (`true`) or counted as a repeat.
    fn admit(&self, key: Key, now: Instant) -> bool {
        let mut s = self.lock();
        if let Some(e) = s.entries.get_mut(&key) {
            e.suppressed += 1;
            return false;
        }
        if s.entries.len() >= MAX_TRACKED {
            *s.overflow.entry(key.level).or_default() += 1;
            s.overflow_since.get_or_insert(now);
            return false;
        }
        s.entries.insert(key, Entry { window_start: now, suppressed: 0 });
        true
    }

    /// The summaries of every window that has ended by `now`; lines quiet for a whole
    /// window are forgotten (so their next occurrence is written again). With `all`,
    /// every pending count is summarised whatever its window (at exit).
    fn take_summaries(&self, now: Instant, all: bool) -> Vec<Summary> {
        let window = self.window;
        let mut s = self.lock();
        let mut out = Vec::new();
        s.entries.retain(|key, e| {
            let elapsed = now.saturating_duration_since(e.window_start);
            if !all && elapsed < window {
                return true;
            }
            if e.suppressed == 0 {
                return false;
            }
            out.push(Summary {
                level: key.level,
                text: format!(
                    "{}: \"{}\" repeated {} times in the last {:.0} s",
                    key.target,
                    key.text,
                    e.suppressed,
                    elapsed.as_secs_f64().max(1.0)
                ),
            });
            e.suppressed = 0;
            e.window_start = now;
            true
        });
        if let Some(since) = s.overflow_since {
            let elapsed = now.saturating_duration_since(since);
            if all || elapsed >= window {
                let mut overflow: Vec<(Level, u64)> = s.overflow.drain().collect();
                overflow.sort_by_key(|(level, _)| std::cmp::Reverse(*level));
                for (level, n) in overflow {
                    out.push(Summary {
                        level,
                        text: format!(
                            "{n} further lines suppressed in the last {:.0} s (more than {MAX_TRACKED} distinct lines repeating)",
                            elapsed.as_secs_f64().max(1.0)
                        ),
                    });
                }
                s.overflow_since = None;
            }
        }
        out.sort_by(|a, b| a.text.cmp(&b.text));
        out
    }

    /// Writes the summaries of every window ended by `now`. Must be called outside
    /// the subscriber (the flusher thread does it once a second).
    pub fn flush_at(&self, now: Instant) {
        emit(self.take_summaries(now, false));
    }

    /// Writes every pending count (at exit).
    pub fn flush_all(&self) {
        emit(self.take_summaries(Instant::now(), true));
    }
}

fn emit(summaries: Vec<Summary>) {
    for s in summaries {
        match s.level {
            Level::ERROR => tracing::error!(target: SUMMARY_TARGET, "{}", s.text),
            Level::WARN => tracing::warn!(target: SUMMARY_TARGET, "{}", s.text),
            Level::INFO => tracing::info!(target: SUMMARY_TARGET, "{}", s.text),
            Level::DEBUG => tracing::debug!(target: SUMMARY_TARGET, "{}", s.text),
            _ => tracing::trace!(target: SUMMARY_TARGET, "{}", s.text),
        }
    }
}

impl<S: Subscriber> Layer<S> for RateLimit {
    fn event_enabled(&self, event: &Event<'_>, _ctx: Context<'_, S>) -> bool {
        let meta = event.metadata();
        if meta.target() == SUMMARY_TARGET {
            return true;
        }
        let mut line = LineText::default();
        event.record(&mut line);
        let mut text = line.text;
        if let Some((cut, _)) = text.char_indices().nth(MAX_KEY_CHARS) {
            text.truncate(cut);
        }
        let target = line.target.unwrap_or_else(|| meta.target().to_string());
        self.admit(Key { level: *meta.level(), target, text }, Instant::now())
    }
}

/// Keeps the flusher running; dropping it writes the counts still pending.
pub struct LogGuard {
    limit: RateLimit,
    stop: Arc<(Mutex<bool>, std::sync::Condvar)>,
    flusher: Option<std::thread::JoinHandle<()>>,
}

impl Drop for LogGuard {
    fn drop(&mut self) {
        let (lock, cvar) = &*self.stop;
        *lock.lock().unwrap_or_else(|e| e.into_inner()) = true;
        cvar.notify_all();
        if let Some(t) = self.flusher.take() {
            let _ = t.join();
        }
        self.limit.flush_all();
    }
}

/// The filter in force: `RUST_LOG` when set (and valid), else [`DEFAULT_FILTER`].
pub fn filter() -> EnvFilter {
    EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(DEFAULT_FILTER))
}

/// Whether log lines carry ANSI colour: stderr is a terminal and `NO_COLOR` is unset.
fn colour() -> bool {
    use std::io::IsTerminal;
    std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
}

/// Installs the policy for the process (stderr, [`filter`], rate limiting) and starts
/// the thread that writes the summaries. Keep the guard until exit.
pub fn init() -> LogGuard {
    let limit = RateLimit::new(REPEAT_WINDOW);
    tracing_subscriber::registry()
        .with(filter())
        .with(limit.clone())
        // Colour only for a person at a terminal: journald, files and pipes get plain
        // text (NO_COLOR, the common convention, turns it off there too).
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_ansi(colour()))
        // Inert until the node starts; then its INFO and above also go to /rosout.
        .with(crate::ros::rosout::layer())
        .init();
    let stop = Arc::new((Mutex::new(false), std::sync::Condvar::new()));
    let flusher = {
        let (limit, stop) = (limit.clone(), stop.clone());
        std::thread::Builder::new()
            .name("georef-log".into())
            .spawn(move || {
                let (lock, cvar) = &*stop;
                let mut stopped = lock.lock().unwrap_or_else(|e| e.into_inner());
                while !*stopped {
                    stopped = cvar.wait_timeout(stopped, Duration::from_secs(1)).unwrap_or_else(|e| e.into_inner()).0;
                    limit.flush_at(Instant::now());
                }
            })
            .ok()
    };
    LogGuard { limit, stop, flusher }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::fmt::MakeWriter;

    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);

    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl<'a> MakeWriter<'a> for Buf {
        type Writer = Buf;
        fn make_writer(&'a self) -> Buf {
            self.clone()
        }
    }

    impl Buf {
        fn lines(&self) -> Vec<String> {
            String::from_utf8(self.0.lock().unwrap().clone()).unwrap().lines().map(str::to_string).collect()
        }
    }

    #[test]
    fn repeats_are_counted_and_summarised_once_per_window() {
        let buf = Buf::default();
        let limit = RateLimit::new(Duration::from_secs(10));
        let subscriber = tracing_subscriber::registry()
            .with(EnvFilter::new("info"))
            .with(limit.clone())
            .with(tracing_subscriber::fmt::layer().with_writer(buf.clone()).with_ansi(false).without_time());
        let t0 = Instant::now();
        tracing::subscriber::with_default(subscriber, || {
            for _ in 0..813 {
                tracing::warn!("frames dropped");
            }
            tracing::warn!("something else");
            for step in 0..3 {
                tracing::info!(step, "training step");
            }
            limit.flush_at(t0 + Duration::from_secs(3));
            assert_eq!(buf.lines().len(), 5, "{:#?}", buf.lines());
            limit.flush_at(t0 + Duration::from_secs(11));
            // Still repeating: only the summary per window.
            for _ in 0..5 {
                tracing::warn!("frames dropped");
            }
            limit.flush_at(t0 + Duration::from_secs(22));
            // A quiet window forgets the line; its next occurrence is written again.
            limit.flush_at(t0 + Duration::from_secs(33));
            tracing::warn!("frames dropped");
        });
        let lines = buf.lines();
        let summary = |n: u64| format!("georef::log: georef::ros::logging::tests: \"frames dropped\" repeated {n} times in the last");
        assert_eq!(lines.len(), 8, "{lines:#?}");
        assert!(lines[0].contains("WARN") && lines[0].ends_with("frames dropped"), "{}", lines[0]);
        assert!(lines[1].ends_with("something else"));
        assert!(lines[2].ends_with("training step step=0") || lines[2].contains("step=0"), "{}", lines[2]);
        assert!(lines[4].contains("step=2"));
        assert!(lines[5].contains("WARN") && lines[5].contains(&summary(812)), "{}", lines[5]);
        assert!(lines[5].ends_with("in the last 11 s"), "{}", lines[5]);
        assert!(lines[6].contains(&summary(5)), "{}", lines[6]);
        assert!(lines[7].ends_with("frames dropped") && !lines[7].contains("repeated"), "{}", lines[7]);
    }

    #[test]
    fn exit_flushes_pending_counts_and_overflow_is_counted() {
        let limit = RateLimit::new(Duration::from_secs(10));
        let t0 = Instant::now();
        let key = |i: usize| Key { level: Level::WARN, target: "t".into(), text: format!("line {i}") };
        for i in 0..MAX_TRACKED {
            assert!(limit.admit(key(i), t0));
        }
        assert!(!limit.admit(key(0), t0));
        assert!(!limit.admit(key(MAX_TRACKED), t0), "a new line beyond the table is counted, not written");
        assert!(limit.take_summaries(t0 + Duration::from_secs(1), false).is_empty());
        let s = limit.take_summaries(t0 + Duration::from_secs(2), true);
        assert_eq!(s.len(), 2, "{s:?}");
        assert!(s.iter().any(|s| s.text.starts_with("1 further lines suppressed")), "{s:?}");
        assert!(s.iter().any(|s| s.text == "t: \"line 0\" repeated 1 times in the last 2 s"), "{s:?}");
    }

    #[test]
    fn default_filter_keeps_georef_info_and_dependency_errors_only() {
        let buf = Buf::default();
        let subscriber = tracing_subscriber::registry()
            .with(EnvFilter::new(DEFAULT_FILTER))
            .with(tracing_subscriber::fmt::layer().with_writer(buf.clone()).with_ansi(false));
        tracing::subscriber::with_default(subscriber, || {
            tracing::info!(target: "georef::ros::node", "node up");
            tracing::info!(target: "rustdds::mio_source::bridge_1", "PollEventSender.send: Resource temporarily unavailable");
            tracing::warn!(target: "rustdds::network::udp_sender", "send_to_locator: Message size = 4000");
            tracing::warn!(target: "ros2_client::distributions", "ROS_DISTRO is not set");
            tracing::error!(target: "rustdds::discovery", "a real dependency error");
        });
        let lines = buf.lines();
        assert_eq!(lines.len(), 2, "{lines:#?}");
        assert!(lines[0].ends_with("node up") && lines[1].ends_with("a real dependency error"));
    }
}
