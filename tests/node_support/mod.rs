//! Shared by the node tests: private network namespaces and child processes.
#![allow(dead_code)] // each test file uses a different part

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The `georef` binary under test.
pub fn georef_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_georef"))
}

/// The crate root.
pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Inside the namespace, returns `true` and the test body runs. Outside, re-runs this
/// one test (by exact name) under `unshare -n` with multicast loopback, asserts that
/// it passed, and returns `false` so the caller returns.
pub fn enter_netns(test_name: &str) -> bool {
    if std::env::var_os("GEOREF_IN_NETNS").is_some() {
        return true;
    }
    let exe = std::env::current_exe().expect("test executable path");
    let out = Command::new(root().join("tests/netns.sh"))
        .arg(exe)
        .args([test_name, "--exact", "--nocapture", "--test-threads=1"])
        .output()
        .expect("running tests/netns.sh (needs unshare and root)");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "test {test_name} failed inside its network namespace:\n{text}");
    assert!(text.contains("1 passed"), "test {test_name} did not run inside the namespace:\n{text}");
    false
}

/// A child process killed when dropped (so a failing test leaves nothing behind).
pub struct ChildGuard(pub Option<Child>);

impl ChildGuard {
    /// Starts `georef <args>` with stderr captured in `log`.
    pub fn georef(args: &[&str], log: &Path) -> ChildGuard {
        let err = std::fs::File::create(log).expect("log file");
        let child = Command::new(georef_bin())
            .args(args)
            .current_dir(root())
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .expect("starting georef");
        ChildGuard(Some(child))
    }

    /// Sends a signal and waits up to `limit` for the exit; returns the exit code and
    /// how long it took.
    pub fn signal_and_wait(&mut self, signal: &str, limit: Duration) -> (Option<i32>, Duration) {
        let child = self.0.as_mut().expect("child still running");
        let start = Instant::now();
        let _ = Command::new("kill").args([&format!("-{signal}"), &child.id().to_string()]).status();
        loop {
            if let Ok(Some(status)) = child.try_wait() {
                self.0 = None;
                return (status.code(), start.elapsed());
            }
            if start.elapsed() > limit {
                return (None, start.elapsed());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits for a normal exit within `limit`.
    pub fn wait(&mut self, limit: Duration) -> Option<i32> {
        let child = self.0.as_mut()?;
        let start = Instant::now();
        while start.elapsed() < limit {
            if let Ok(Some(status)) = child.try_wait() {
                self.0 = None;
                return status.code();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Waits until `log` contains `needle` (bounded).
pub fn wait_for_log(log: &Path, needle: &str, limit: Duration) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if std::fs::read_to_string(log).is_ok_and(|s| s.contains(needle)) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// Writes random compact GeoReF weights (and the config JSON beside them) into `dir`:
/// the node and replay give the same results with any weights, so tests need no
/// trained model.
pub fn random_model(dir: &Path) -> PathBuf {
    use georef::model::{Config, GeoRef};
    let cfg = Config::compact();
    let path = dir.join("random_compact.safetensors");
    let varmap = candle_nn::VarMap::new();
    GeoRef::from_varmap(&cfg, &varmap, &candle_core::Device::Cpu).expect("random network");
    varmap.save(&path).expect("saving random weights");
    cfg.save(&Config::path_beside(&path)).expect("saving the config");
    path
}
