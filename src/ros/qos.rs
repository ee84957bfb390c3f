//! The QoS profiles the node offers as parameter choices.
//!
//! Explicit profiles rather than library defaults, so that compatibility with other
//! vendors' publishers is a documented choice (see launch_notes.md).

use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::QosProfile;
use std::time::Duration;

/// A named QoS profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QosChoice {
    /// rclcpp's `SensorDataQoS`: best effort, volatile, keep last 5. A best-effort
    /// reader matches both reliable and best-effort writers.
    SensorData,
    /// The ROS 2 default: reliable, volatile, keep last 10 (what `ros2 bag play` offers).
    Reliable,
    /// Best effort, volatile, keep last 10.
    BestEffort,
}

impl QosChoice {
    /// The accepted parameter values.
    pub const NAMES: &'static [&'static str] = &["sensor_data", "reliable", "best_effort"];

    /// Parses a parameter value.
    pub fn parse(s: &str) -> Option<QosChoice> {
        match s {
            "sensor_data" => Some(QosChoice::SensorData),
            "reliable" => Some(QosChoice::Reliable),
            "best_effort" => Some(QosChoice::BestEffort),
            _ => None,
        }
    }

    /// The parameter spelling.
    pub fn name(self) -> &'static str {
        match self {
            QosChoice::SensorData => "sensor_data",
            QosChoice::Reliable => "reliable",
            QosChoice::BestEffort => "best_effort",
        }
    }

    /// The profile, with the history depth raised to at least `min_depth` so that a
    /// frame's three messages are not lost to each other.
    pub fn profile(self, min_depth: usize) -> QosProfile {
        let (reliability, depth) = match self {
            QosChoice::SensorData => (Reliability::BestEffort, 5),
            // A full send window must not stall the worker: wait briefly, then drop.
            QosChoice::Reliable => (
                Reliability::Reliable { when_full: WhenFull::Wait(Duration::from_millis(20)) },
                10,
            ),
            QosChoice::BestEffort => (Reliability::BestEffort, 10),
        };
        QosProfile::subscription_default()
            .reliability(reliability)
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth: depth.max(min_depth) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_profiles_are_explicit() {
        for n in QosChoice::NAMES {
            assert_eq!(QosChoice::parse(n).unwrap().name(), *n);
        }
        assert_eq!(QosChoice::parse("x"), None);
        let p = QosChoice::SensorData.profile(1);
        assert_eq!(p.reliability, Reliability::BestEffort);
        assert_eq!(p.history, History::KeepLast { depth: 5 });
        assert_eq!(QosChoice::Reliable.profile(50).history, History::KeepLast { depth: 50 });
    }
}
