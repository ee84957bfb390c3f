//! The `offered_qos_profiles` channel metadata, as rosbag2 (metadata version 9, Jazzy)
//! serializes it: a YAML list with one profile per publisher, enum policies as their
//! rmw names and durations as `sec`/`nsec`.

/// History policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum History {
    /// Keep the last `depth` samples.
    KeepLast,
    /// Keep every sample.
    KeepAll,
}

/// Reliability policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    /// Retransmit until acknowledged.
    Reliable,
    /// Send once (the sensor-data profile).
    BestEffort,
}

/// Durability policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    /// Late joiners get nothing old.
    Volatile,
    /// Late joiners get the last `depth` samples (latched topics such as camera_info).
    TransientLocal,
}

/// The policies of one offered QoS profile that matter for matching; deadline,
/// lifespan and liveliness lease are the rmw defaults (infinite), liveliness automatic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// History.
    pub history: History,
    /// Queue depth.
    pub depth: u32,
    /// Reliability.
    pub reliability: Reliability,
    /// Durability.
    pub durability: Durability,
}

impl Default for Qos {
    /// The rclcpp default: keep last 10, reliable, volatile.
    fn default() -> Self {
        Qos {
            history: History::KeepLast,
            depth: 10,
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
        }
    }
}

/// `RMW_DURATION_INFINITE` as rmw reports it: `{9223372036 s, 854775807 ns}`.
const INFINITE: (u64, u64) = (9_223_372_036, 854_775_807);

impl Qos {
    /// The sensor-data profile: keep last 5, best effort, volatile.
    pub const SENSOR_DATA: Qos = Qos {
        history: History::KeepLast,
        depth: 5,
        reliability: Reliability::BestEffort,
        durability: Durability::Volatile,
    };

    /// The YAML of a list holding this one profile, byte for byte as rosbag2 writes it.
    pub fn to_rosbag2_yaml(&self) -> String {
        let history = match self.history {
            History::KeepLast => "keep_last",
            History::KeepAll => "keep_all",
        };
        let reliability = match self.reliability {
            Reliability::Reliable => "reliable",
            Reliability::BestEffort => "best_effort",
        };
        let durability = match self.durability {
            Durability::Volatile => "volatile",
            Durability::TransientLocal => "transient_local",
        };
        let (s, ns) = INFINITE;
        format!(
            "- history: {history}\n  depth: {depth}\n  reliability: {reliability}\n  durability: {durability}\n  \
             deadline:\n    sec: {s}\n    nsec: {ns}\n  lifespan:\n    sec: {s}\n    nsec: {ns}\n  \
             liveliness: automatic\n  liveliness_lease_duration:\n    sec: {s}\n    nsec: {ns}\n  \
             avoid_ros_namespace_conventions: false",
            depth = self.depth
        )
    }

    /// The profiles of an `offered_qos_profiles` value, in the string form (Jazzy) or the
    /// integer form older rosbag2 versions wrote. Unrecognized entries are skipped, so a
    /// foreign bag never fails here; callers fall back to [`Qos::default`].
    pub fn parse_rosbag2_yaml(yaml: &str) -> Vec<Qos> {
        let mut out = Vec::new();
        let mut current: Option<Qos> = None;
        for raw in yaml.lines() {
            let starts_item = raw.trim_start().starts_with("- ");
            let line = raw.trim_start().trim_start_matches("- ").trim();
            if starts_item {
                out.extend(current.take());
                current = Some(Qos::default());
            }
            let Some(q) = current.as_mut() else { continue };
            let Some((key, value)) = line.split_once(':') else {
                continue;
            };
            let value = value.trim().trim_matches('"');
            match key.trim() {
                "history" => match value {
                    "keep_all" | "2" => q.history = History::KeepAll,
                    "keep_last" | "1" => q.history = History::KeepLast,
                    _ => {}
                },
                "depth" => {
                    if let Ok(d) = value.parse() {
                        q.depth = d;
                    }
                }
                "reliability" => match value {
                    "best_effort" | "2" => q.reliability = Reliability::BestEffort,
                    "reliable" | "1" => q.reliability = Reliability::Reliable,
                    _ => {}
                },
                "durability" => match value {
                    "transient_local" | "1" => q.durability = Durability::TransientLocal,
                    "volatile" | "2" => q.durability = Durability::Volatile,
                    _ => {}
                },
                _ => {}
            }
        }
        out.extend(current);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_round_trips_and_reads_the_integer_form() {
        for q in [
            Qos::default(),
            Qos::SENSOR_DATA,
            Qos {
                durability: Durability::TransientLocal,
                depth: 1,
                ..Qos::default()
            },
        ] {
            assert_eq!(Qos::parse_rosbag2_yaml(&q.to_rosbag2_yaml()), vec![q]);
        }
        let old = "- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n  deadline:\n    sec: 0\n    nsec: 0\n\
                   - history: 1\n  depth: 7\n  reliability: 1\n  durability: 2\n";
        let parsed = Qos::parse_rosbag2_yaml(old);
        assert_eq!(parsed.len(), 2);
        assert_eq!(parsed[0].reliability, Reliability::BestEffort);
        assert_eq!(parsed[0].durability, Durability::TransientLocal);
        assert_eq!(
            parsed[1],
            Qos {
                depth: 7,
                ..Qos::default()
            }
        );
        assert!(Qos::parse_rosbag2_yaml("").is_empty());
    }
}
