//! `builtin_interfaces`: time stamps and durations.

use super::{ros_message, Definition};
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the epoch.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize,
)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, in `[0, 1e9)`.
    pub nanosec: u32,
}

impl Time {
    /// The stamp as nanoseconds since the epoch (negative stamps clamp to 0), the unit of
    /// MCAP log times.
    pub fn as_nanos(&self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + self.nanosec as u64
    }

    /// The stamp for nanoseconds since the epoch (seconds saturate at `i32::MAX`).
    pub fn from_nanos(ns: u64) -> Time {
        Time {
            sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `builtin_interfaces/msg/Duration`.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize,
)]
pub struct Duration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, in `[0, 1e9)`.
    pub nanosec: u32,
}

impl From<std::time::Duration> for Duration {
    fn from(d: std::time::Duration) -> Self {
        Duration {
            sec: d.as_secs().min(i32::MAX as u64) as i32,
            nanosec: d.subsec_nanos(),
        }
    }
}

/// The definition of [`Time`].
pub static TIME: Definition = Definition {
    package: "builtin_interfaces",
    name: "Time",
    text: "int32 sec\nuint32 nanosec\n",
    deps: &[],
};

/// The definition of [`Duration`].
pub static DURATION: Definition = Definition {
    package: "builtin_interfaces",
    name: "Duration",
    text: "int32 sec\nuint32 nanosec\n",
    deps: &[],
};

ros_message!(Time, TIME);
ros_message!(Duration, DURATION);
