//! `/rosout`: the node's own log lines at INFO and above as `rcl_interfaces/msg/Log`,
//! with rclcpp's rosout QoS (reliable, transient local, keep last 1000, 10 s lifespan),
//! so `ros2 topic echo /rosout` and rqt_console show them as for any C++ node.
//!
//! [`layer`] is a `tracing` layer installed once at start-up; it stays inert until a
//! node calls [`Rosout::start`]. Log lines travel through a bounded channel to a
//! publishing thread, so logging never blocks on DDS and a full channel drops lines
//! rather than stalling the caller.

use ros2_client::log::Log;
use ros2_client::qos::{Durability, History, Reliability};
use ros2_client::{Context, Node, Publisher, QosProfile};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Mutex;
use std::time::Duration;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context as LayerContext, Layer};

/// Log lines waiting for the publisher; rclcpp's rosout history depth.
const DEPTH: usize = 1000;

/// Only the project's own events are the node's log; RustDDS and ros2-client lines
/// are library diagnostics (and publishing them could feed back into themselves).
const OWN_TARGET: &str = "georef";

/// Where [`RosoutLayer`] sends, while a node is running.
static SINK: Mutex<Option<Sink>> = Mutex::new(None);

struct Sink {
    tx: SyncSender<Log>,
    logger: String,
}

/// The `tracing` layer that forwards INFO, WARN and ERROR events to `/rosout`.
pub fn layer() -> RosoutLayer {
    RosoutLayer
}

/// See [`layer`].
#[derive(Debug, Clone, Copy)]
pub struct RosoutLayer;

/// The message text of an event, and its other fields as `key=value`.
#[derive(Default)]
struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        use std::fmt::Write as _;
        if !self.0.is_empty() {
            self.0.push(' ');
        }
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, "{}={value:?}", field.name());
        }
    }
}

/// The `rcl_interfaces/msg/Log` level of a `tracing` level (rosout carries INFO and up).
fn ros_level(level: &Level) -> Option<u8> {
    match *level {
        Level::ERROR => Some(Log::ERROR),
        Level::WARN => Some(Log::WARN),
        Level::INFO => Some(Log::INFO),
        _ => None,
    }
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: LayerContext<'_, S>) {
        let meta = event.metadata();
        let Some(level) = ros_level(meta.level()) else { return };
        if !meta.target().starts_with(OWN_TARGET) {
            return;
        }
        let guard = SINK.lock().unwrap_or_else(|e| e.into_inner());
        let Some(sink) = guard.as_ref() else { return };
        let mut text = Text::default();
        event.record(&mut text);
        let log = Log {
            stamp: ros2_client::builtin_interfaces::Time::now(),
            level,
            name: sink.logger.clone(),
            msg: text.0,
            file: meta.file().unwrap_or("").to_string(),
            function: meta.module_path().unwrap_or("").to_string(),
            line: meta.line().unwrap_or(0),
        };
        // Full: the publisher is behind; dropping a line beats blocking the caller.
        if let Err(TrySendError::Disconnected(_)) = sink.tx.try_send(log) {
            drop(guard);
            SINK.lock().unwrap_or_else(|e| e.into_inner()).take();
        }
    }
}

/// The rosout logger name of a node, as rcl derives it: the fully qualified name
/// without the leading slash, with dots for slashes (`/robot/georef_refiner` →
/// `robot.georef_refiner`).
pub fn logger_name(fq_name: &str) -> String {
    fq_name.trim_start_matches('/').replace('/', ".")
}

/// rcl's `rmw_qos_profile_rosout_default`.
fn qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable { when_full: ros2_client::qos::WhenFull::Wait(Duration::from_millis(10)) })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: DEPTH })
        .lifespan(Some(Duration::from_secs(10)))
}

/// The running `/rosout` publisher of a node.
pub struct Rosout {
    thread: std::thread::JoinHandle<()>,
}

impl Rosout {
    /// Creates the node's `/rosout` writer and starts forwarding log lines to it.
    pub fn start(node: &mut Node, context: &Context, fq_name: &str) -> anyhow::Result<Rosout> {
        use anyhow::Context as _;
        let publisher: Publisher<Log> =
            node.create_publisher(&context.get_rosout_topic(), Some(qos())).context("creating the /rosout writer")?;
        let (tx, rx) = sync_channel::<Log>(DEPTH);
        *SINK.lock().unwrap_or_else(|e| e.into_inner()) = Some(Sink { tx, logger: logger_name(fq_name) });
        let thread = std::thread::Builder::new()
            .name("georef-rosout".into())
            .spawn(move || {
                for log in rx {
                    // Not logged: a log line about a failed log line would loop.
                    let _ = publisher.publish(log);
                }
            })
            .context("starting the rosout thread")?;
        Ok(Rosout { thread })
    }

    /// Stops forwarding and drops the writer (before the participant goes, so that its
    /// removal reaches the peers).
    pub fn stop(self) {
        SINK.lock().unwrap_or_else(|e| e.into_inner()).take();
        let _ = self.thread.join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logger_names_and_levels_follow_rcl() {
        assert_eq!(logger_name("/georef_refiner"), "georef_refiner");
        assert_eq!(logger_name("/robot/georef_refiner"), "robot.georef_refiner");
        assert_eq!(ros_level(&Level::WARN), Some(30));
        assert_eq!(ros_level(&Level::INFO), Some(20));
        assert_eq!(ros_level(&Level::DEBUG), None);
    }
}
