//! SIGINT / SIGTERM as a flag, for the synchronous loops of `play` and `record`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Set once SIGINT or SIGTERM arrives.
#[derive(Clone)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// Installs the handlers (a small thread waiting on both signals).
    pub fn on_signals() -> std::io::Result<StopFlag> {
        let flag = StopFlag(Arc::new(AtomicBool::new(false)));
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        let f = flag.clone();
        // Register before returning, so a signal that arrives right after is not missed.
        let mut term = rt.block_on(async { tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) })?;
        let mut int = rt.block_on(async { tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt()) })?;
        std::thread::Builder::new().name("georef-signals".into()).spawn(move || {
            rt.block_on(async {
                tokio::select! {
                    _ = term.recv() => {}
                    _ = int.recv() => {}
                }
            });
            f.0.store(true, Ordering::SeqCst);
        })?;
        Ok(flag)
    }

    /// Whether a stop was requested.
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// Sleeps up to `d`, waking early (within 10 ms) when the flag is set.
    pub fn sleep(&self, d: std::time::Duration) {
        let end = std::time::Instant::now() + d;
        while !self.is_set() {
            let now = std::time::Instant::now();
            if now >= end {
                break;
            }
            std::thread::sleep((end - now).min(std::time::Duration::from_millis(10)));
        }
    }
}
