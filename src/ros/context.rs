//! The DDS participant, configured from the standard ROS 2 environment.
//!
//! `ROS_DOMAIN_ID` picks the domain; `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` (or the
//! older `ROS_LOCALHOST_ONLY=1`) keeps discovery and traffic on the loopback interface,
//! as rmw implementations do.

use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::Context;
use std::net::{IpAddr, Ipv4Addr};

/// Why the environment does not describe a usable participant.
#[derive(Debug, thiserror::Error)]
pub enum ContextError {
    /// `ROS_DOMAIN_ID` is not an integer in 0..=232.
    #[error("ROS_DOMAIN_ID={0:?} is not a domain id (an integer 0..=232)")]
    DomainId(String),
    /// `ROS_AUTOMATIC_DISCOVERY_RANGE` has a value ROS 2 does not define.
    #[error("ROS_AUTOMATIC_DISCOVERY_RANGE={0:?} is not one of SUBNET, LOCALHOST, OFF, SYSTEM_DEFAULT")]
    Range(String),
    /// RustDDS could not create the participant (sockets, ports).
    #[error("cannot create the DDS participant: {0}")]
    Dds(String),
}

/// How far automatic discovery reaches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiscoveryRange {
    /// The local subnet (the default).
    Subnet,
    /// This host only (loopback).
    Localhost,
}

/// The participant settings read from the environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DdsEnv {
    /// The DDS domain.
    pub domain_id: u16,
    /// The discovery range.
    pub range: DiscoveryRange,
}

impl DdsEnv {
    /// Reads `ROS_DOMAIN_ID`, `ROS_AUTOMATIC_DISCOVERY_RANGE` and `ROS_LOCALHOST_ONLY`.
    pub fn from_env() -> Result<DdsEnv, ContextError> {
        Self::from_vars(|k| std::env::var(k).ok())
    }

    /// Like [`DdsEnv::from_env`] with the variables given by `get`.
    pub fn from_vars(get: impl Fn(&str) -> Option<String>) -> Result<DdsEnv, ContextError> {
        let domain_id = match get("ROS_DOMAIN_ID").filter(|s| !s.trim().is_empty()) {
            None => 0,
            Some(s) => s
                .trim()
                .parse::<u16>()
                .ok()
                .filter(|d| *d <= 232)
                .ok_or(ContextError::DomainId(s))?,
        };
        let range = match get("ROS_AUTOMATIC_DISCOVERY_RANGE").filter(|s| !s.trim().is_empty()) {
            Some(s) => match s.trim() {
                "LOCALHOST" => DiscoveryRange::Localhost,
                // OFF still lets a process talk to itself; the loopback is the closest.
                "OFF" => {
                    tracing::warn!("ROS_AUTOMATIC_DISCOVERY_RANGE=OFF: restricting discovery to localhost");
                    DiscoveryRange::Localhost
                }
                "SUBNET" | "SYSTEM_DEFAULT" => DiscoveryRange::Subnet,
                _ => return Err(ContextError::Range(s)),
            },
            None if get("ROS_LOCALHOST_ONLY").as_deref() == Some("1") => DiscoveryRange::Localhost,
            None => DiscoveryRange::Subnet,
        };
        Ok(DdsEnv { domain_id, range })
    }

    /// Creates the ros2-client context (one DDS participant).
    pub fn context(&self) -> Result<Context, ContextError> {
        let mut builder = DomainParticipantBuilder::new(self.domain_id);
        if self.range == DiscoveryRange::Localhost {
            builder = builder.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
        }
        let participant = builder.build().map_err(|e| ContextError::Dds(e.to_string()))?;
        Context::from_domain_participant(participant).map_err(|e| ContextError::Dds(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &[(&str, &str)]) -> Result<DdsEnv, ContextError> {
        let pairs: Vec<(String, String)> = pairs.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect();
        DdsEnv::from_vars(|k| pairs.iter().find(|(a, _)| a == k).map(|(_, b)| b.clone()))
    }

    #[test]
    fn reads_domain_and_range() {
        assert_eq!(env(&[]).unwrap(), DdsEnv { domain_id: 0, range: DiscoveryRange::Subnet });
        let e = env(&[("ROS_DOMAIN_ID", "42"), ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")]).unwrap();
        assert_eq!(e, DdsEnv { domain_id: 42, range: DiscoveryRange::Localhost });
        assert_eq!(env(&[("ROS_LOCALHOST_ONLY", "1")]).unwrap().range, DiscoveryRange::Localhost);
        assert!(matches!(env(&[("ROS_DOMAIN_ID", "300")]), Err(ContextError::DomainId(_))));
        assert!(matches!(env(&[("ROS_DOMAIN_ID", "x")]), Err(ContextError::DomainId(_))));
        assert!(matches!(env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "MOON")]), Err(ContextError::Range(_))));
    }
}
