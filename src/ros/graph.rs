//! What the node sees of its peers: matched publishers and subscribers per topic, with
//! their types checked.
//!
//! RustDDS matches endpoints by topic name alone (it never compares type names), so a
//! `std_msgs/String` publisher on `/camera/camera_info` would count as a match. This
//! watch reads the participant's discovery events instead: a peer counts as matched
//! only if RustDDS matched it *and* its type name (and, when both sides announce one,
//! its RIHS01 type hash) equals ours; any other peer on the topic is a warning that
//! names both types.

use crate::msgs::type_hash;
use rustdds::{DomainParticipantStatusEvent, GUID};
use std::collections::{BTreeSet, HashMap, HashSet};

/// One of the node's own endpoints.
#[derive(Debug, Clone)]
pub struct LocalEndpoint {
    /// The endpoint's GUID.
    pub guid: GUID,
    /// The ROS topic name (`/camera/camera_info`).
    pub topic: String,
    /// The DDS type name (`sensor_msgs::msg::dds_::CameraInfo_`).
    pub type_name: String,
    /// Its RIHS01 hash.
    pub type_hash: String,
    /// What its peers are: `"publishers"` for a subscription, `"subscribers"` for a publisher.
    pub peers: &'static str,
}

/// A discovered remote endpoint.
#[derive(Debug, Clone)]
struct Remote {
    topic: String,
    type_name: String,
    type_hash: Option<String>,
}

/// `pkg/msg/Type` for `pkg::msg::dds_::Type_` (other names as they are).
pub fn ros_type_name(dds: &str) -> String {
    match dds.split_once("::dds_::") {
        Some((pkg, ty)) => format!("{}/{}", pkg.replace("::", "/"), ty.strip_suffix('_').unwrap_or(ty)),
        None => dds.to_string(),
    }
}

/// The node's view of its matches; fed with discovery events, logs changes.
#[derive(Debug)]
pub struct GraphWatch {
    locals: Vec<LocalEndpoint>,
    remotes: HashMap<GUID, Remote>,
    matched: HashMap<GUID, BTreeSet<GUID>>,
    logged: HashMap<GUID, usize>,
    warned: HashSet<GUID>,
}

impl GraphWatch {
    /// Watches the given endpoints.
    pub fn new(locals: Vec<LocalEndpoint>) -> GraphWatch {
        GraphWatch { locals, remotes: HashMap::new(), matched: HashMap::new(), logged: HashMap::new(), warned: HashSet::new() }
    }

    /// Takes in one discovery event.
    pub fn event(&mut self, event: &DomainParticipantStatusEvent) {
        use DomainParticipantStatusEvent as E;
        match event {
            E::ReaderDetected { reader: d } | E::WriterDetected { writer: d } => {
                let remote = Remote {
                    topic: d.topic_name.clone(),
                    type_name: d.type_name.clone(),
                    type_hash: type_hash::from_user_data(&d.user_data).map(str::to_string),
                };
                self.remotes.insert(d.guid, remote);
            }
            E::RemoteReaderMatched { local_writer: local, remote_reader: remote }
            | E::RemoteWriterMatched { local_reader: local, remote_writer: remote } => {
                self.matched.entry(*local).or_default().insert(*remote);
            }
            E::ReaderLost { guid, .. } | E::WriterLost { guid, .. } => self.forget(|g| g == guid),
            E::ParticipantLost { id, .. } => self.forget(|g| g.prefix == *id),
            _ => {}
        }
    }

    fn forget(&mut self, gone: impl Fn(&GUID) -> bool) {
        self.remotes.retain(|g, _| !gone(g));
        self.warned.retain(|g| !gone(g));
        for set in self.matched.values_mut() {
            set.retain(|g| !gone(g));
        }
    }

    /// Why a discovered peer of `local` does not fit it, if it does not.
    fn misfit(local: &LocalEndpoint, remote: &Remote) -> Option<String> {
        if remote.type_name != local.type_name {
            return Some(format!(
                "a peer of type {} is on {}, whose type here is {}: ignored (not a match)",
                ros_type_name(&remote.type_name),
                local.topic,
                ros_type_name(&local.type_name)
            ));
        }
        match &remote.type_hash {
            Some(h) if *h != local.type_hash => Some(format!(
                "a peer on {} has type {} with hash {h}, but this node's definition hashes to {}: \
                 the two .msg definitions differ; ignored (not a match)",
                local.topic,
                ros_type_name(&local.type_name),
                local.type_hash
            )),
            _ => None,
        }
    }

    /// How many peers of a local endpoint are matched and of the right type.
    pub fn matched(&self, local: &GUID) -> usize {
        let Some(l) = self.locals.iter().find(|l| l.guid == *local) else { return 0 };
        self.matched
            .get(local)
            .map(|set| set.iter().filter(|g| self.remotes.get(g).is_some_and(|r| Self::misfit(l, r).is_none())).count())
            .unwrap_or(0)
    }

    /// Warnings for peers of the wrong type not yet warned about, and the matched counts
    /// that changed since the last call, as log lines (warnings first).
    pub fn report(&mut self) -> (Vec<String>, Vec<String>) {
        let mut warnings = Vec::new();
        for l in &self.locals {
            let dds_topic = format!("rt{}", l.topic);
            for (g, r) in &self.remotes {
                if r.topic == dds_topic && !self.warned.contains(g) {
                    if let Some(why) = Self::misfit(l, r) {
                        warnings.push(why);
                        self.warned.insert(*g);
                    }
                }
            }
        }
        let mut changes = Vec::new();
        for l in self.locals.clone() {
            let n = self.matched(&l.guid);
            if self.logged.insert(l.guid, n).unwrap_or(0) != n {
                changes.push(format!("{}: {n} matched {}", l.topic, l.peers));
            }
        }
        (warnings, changes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rustdds::EndpointDescription;

    /// A fresh GUID (RustDDS exports no prefix or entity id constructors; a random
    /// participant GUID is as distinct as any).
    fn guid() -> GUID {
        GUID::new_participant_guid()
    }

    fn writer(g: GUID, topic: &str, ty: &str, user_data: &str) -> DomainParticipantStatusEvent {
        DomainParticipantStatusEvent::WriterDetected {
            writer: EndpointDescription {
                updated_time: chrono::Utc::now(),
                guid: g,
                topic_name: topic.into(),
                type_name: ty.into(),
                qos: rustdds::QosPolicyBuilder::new().build(),
                user_data: user_data.as_bytes().to_vec(),
            },
        }
    }

    #[test]
    fn only_peers_of_the_same_type_and_hash_are_matches() {
        let local = guid();
        let hash = format!("RIHS01_{}", "1".repeat(64));
        let mut w = GraphWatch::new(vec![LocalEndpoint {
            guid: local,
            topic: "/camera/camera_info".into(),
            type_name: "sensor_msgs::msg::dds_::CameraInfo_".into(),
            type_hash: hash.clone(),
            peers: "publishers",
        }]);
        let (good, bad, other) = (guid(), guid(), guid());
        w.event(&writer(good, "rt/camera/camera_info", "sensor_msgs::msg::dds_::CameraInfo_", &format!("typehash={hash};")));
        w.event(&writer(bad, "rt/camera/camera_info", "std_msgs::msg::dds_::String_", ""));
        w.event(&writer(other, "rt/camera/camera_info", "sensor_msgs::msg::dds_::CameraInfo_", &format!("typehash=RIHS01_{};", "2".repeat(64))));
        for r in [good, bad, other] {
            w.event(&DomainParticipantStatusEvent::RemoteWriterMatched { local_reader: local, remote_writer: r });
        }
        assert_eq!(w.matched(&local), 1);
        let (warnings, changes) = w.report();
        assert_eq!(warnings.len(), 2, "{warnings:?}");
        assert!(warnings.iter().any(|m| m.contains("std_msgs/msg/String") && m.contains("sensor_msgs/msg/CameraInfo")), "{warnings:?}");
        assert_eq!(changes, vec!["/camera/camera_info: 1 matched publishers".to_string()]);
        assert_eq!(w.report(), (vec![], vec![]), "each thing is said once");
        w.event(&DomainParticipantStatusEvent::ParticipantLost { id: good.prefix, reason: rustdds::LostReason::Disposed });
        assert_eq!(w.report().1, vec!["/camera/camera_info: 0 matched publishers".to_string()]);
        assert_eq!(ros_type_name("rcl_interfaces::msg::dds_::Log_"), "rcl_interfaces/msg/Log");
    }
}
