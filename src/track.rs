//! Tracking between detections: an id's refined pose seeds its next frame.
//!
//! Detectors run at a few hertz, depth cameras at 30. In tracking mode a frame's
//! object cloud whose id has no detection in that frame, but a refined pose no older
//! than [`TrackerConfig::max_age`], is refined from that pose and size like a detection.
//! GeoReF's update is one tracking step when seeded this way. The rules, shared by
//! `georef replay --tracking` and the node's `tracking` parameter (same frames in, same
//! results out):
//!
//! - a successful refinement of a detection (re)starts its id's track, whatever the
//!   track held before; a failed one leaves the track as it was;
//! - a cloud without detection whose id has a track is refined from the track
//!   ([`SOURCE_TRACK`], with its frames since the detection); a failure leaves the track
//!   to age;
//! - a track ends, with a [`StatusCode::TrackLost`] status, when its last refined pose is
//!   older than `max_age` at a frame that has its cloud, when a complete frame no longer
//!   has its cloud, or when a refinement's fit (the inlier fraction of
//!   [`crate::refine::Fit`]) falls under [`TrackerConfig::min_fit`]; a tracked refinement
//!   under the threshold is reported as lost instead of published, a detection's is
//!   published but starts no track;
//! - only complete frames (detections and clouds paired) move tracks; an incomplete
//!   one (a timeout, a dropped frame) just lets them age.
//!
//! Ids must be stable across frames on the input (`docs/bag-layout.md`): a cloud is
//! tracked by its id alone.

use crate::frame::{Failure, Frame, FrameOutput};
use crate::geometry::PoseEstimate;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::SOURCE_TRACK;
use crate::msgs::pointcloud::decode_xyz;
use crate::refine::{Detection, RefineError, Refinement};
use crate::status::StatusCode;
use std::collections::HashMap;
use std::time::Duration;

/// When tracks end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// A track whose last refined pose is older than this (by header stamps) is lost.
    pub max_age: Duration,
    /// A refinement whose fit inlier fraction is below this ends (or does not start)
    /// its id's track; 0 keeps every track.
    pub min_fit: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig { max_age: Duration::from_millis(500), min_fit: 0.5 }
    }
}

#[derive(Debug, Clone)]
struct Track {
    class: String,
    estimate: PoseEstimate,
    stamp: Time,
    score: f64,
    frames_since_detection: u32,
}

/// What [`Tracker::seed`] did to a frame, for [`Tracker::update`] and [`Tracker::annotate`].
#[derive(Debug, Default, Clone, PartialEq)]
pub struct TrackPlan {
    /// Frames since detection of every id the frame refines from a track, or loses.
    tracked: HashMap<String, u32>,
}

impl TrackPlan {
    /// Frames since its detection of an id refined from (or lost by) a track this frame;
    /// `None` for detections and untracked ids.
    pub fn frames_since_detection(&self, id: &str) -> Option<u32> {
        self.tracked.get(id).copied()
    }
}

/// The tracks of one input stream.
#[derive(Debug, Default)]
pub struct Tracker {
    config: TrackerConfig,
    tracks: HashMap<String, Track>,
}

impl Tracker {
    /// No tracks yet.
    pub fn new(config: TrackerConfig) -> Tracker {
        Tracker { config, tracks: HashMap::new() }
    }

    /// Changes when tracks end (the node's live parameters); existing tracks stay.
    pub fn set_config(&mut self, config: TrackerConfig) {
        self.config = config;
    }

    /// Live tracks.
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    /// Whether no track is live.
    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// Ends every track (tracking switched off).
    pub fn clear(&mut self) {
        self.tracks.clear();
    }

    /// Before refining: turns the frame's clouds without detection that have a track
    /// into detections seeded from it (appended after the frame's own detections), and
    /// reports lost tracks as [`StatusCode::TrackLost`] failures.
    pub fn seed(&mut self, frame: &mut Frame) -> TrackPlan {
        let mut plan = TrackPlan::default();
        let Some(unmatched) = frame.unmatched_clouds.take() else {
            return plan;
        };
        let stamp = frame.header.stamp;
        let mut clouds: HashMap<String, _> = unmatched.into_iter().map(|c| (c.id.clone(), c.cloud)).collect();
        let detected: std::collections::HashSet<&str> = frame.detections.iter().map(|d| d.id.as_str()).collect();
        let failed: std::collections::HashSet<&str> = frame
            .failures
            .iter()
            .filter(|f| f.code != StatusCode::NoDetection)
            .map(|f| f.id.as_str())
            .collect();
        let mut ids: Vec<String> = self
            .tracks
            .keys()
            .filter(|id| !detected.contains(id.as_str()) && !failed.contains(id.as_str()))
            .cloned()
            .collect();
        // Seeded detections come in id order, so a frame's batch is the same every run.
        ids.sort();
        let mut lost = Vec::new();
        let mut seeded = Vec::new();
        for id in ids {
            let track = &self.tracks[&id];
            let frames = track.frames_since_detection + 1;
            let Some(cloud) = clouds.remove(&id) else {
                lost.push((id, frames, "its cloud is no longer in the frame".to_string()));
                continue;
            };
            if stamp < track.stamp {
                // An older frame completed late: the track's pose is from its future.
                continue;
            }
            let age_ns = stamp.as_nanos() - track.stamp.as_nanos();
            let max_ns = self.config.max_age.as_nanos() as u64;
            if age_ns > max_ns {
                lost.push((
                    id,
                    frames,
                    format!(
                        "aged out: last refined {:.0} ms before this frame (track_max_age_ms {})",
                        age_ns as f64 / 1e6,
                        self.config.max_age.as_millis()
                    ),
                ));
                continue;
            }
            plan.tracked.insert(id.clone(), frames);
            match decode_xyz(&cloud) {
                Ok(points) => seeded.push((
                    Detection { id: id.clone(), class: track.class.clone(), initial: track.estimate, points },
                    track.score,
                )),
                Err(e) => {
                    replace_failure(frame, &id, &track.class, StatusCode::MalformedCloud, e.to_string());
                }
            }
        }
        for (id, frames, reason) in lost {
            let class = self.tracks.remove(&id).map(|t| t.class).unwrap_or_default();
            replace_failure(frame, &id, &class, StatusCode::TrackLost, reason);
            plan.tracked.insert(id, frames);
        }
        for (det, score) in seeded {
            frame.failures.retain(|f| !(f.id == det.id && f.code == StatusCode::NoDetection));
            frame.detections.push(det);
            frame.scores.push(score);
        }
        plan
    }

    /// After refining `frame` (as [`Tracker::seed`] left it): updates the tracks from
    /// the results, and turns a tracked refinement whose fit is under the threshold
    /// into a [`StatusCode::TrackLost`] error. `fit` gives a refinement's inlier fraction.
    pub fn update(
        &mut self,
        frame: &Frame,
        plan: &TrackPlan,
        results: &mut [Result<Refinement, RefineError>],
        fit: impl Fn(&Refinement) -> f64,
    ) {
        for (i, (det, result)) in frame.detections.iter().zip(results.iter_mut()).enumerate() {
            let Ok(r) = result else { continue };
            let Some(last) = r.trajectory.last() else { continue };
            let tracked = plan.frames_since_detection(&det.id);
            let f = fit(r);
            if !(f >= self.config.min_fit) {
                self.tracks.remove(&det.id);
                if tracked.is_some() {
                    *result = Err(RefineError {
                        id: det.id.clone(),
                        code: StatusCode::TrackLost,
                        reason: format!("fit inlier fraction {f:.3} under the threshold {}", self.config.min_fit),
                    });
                }
                continue;
            }
            self.tracks.insert(
                det.id.clone(),
                Track {
                    class: det.class.clone(),
                    estimate: *last,
                    stamp: frame.header.stamp,
                    score: frame.scores.get(i).copied().unwrap_or(0.0),
                    frames_since_detection: tracked.unwrap_or(0),
                },
            );
        }
    }

    /// Marks the statuses of tracked and lost ids with [`SOURCE_TRACK`] and their
    /// frames since detection.
    pub fn annotate(plan: &TrackPlan, out: &mut FrameOutput) {
        for s in &mut out.statuses {
            if let Some(n) = plan.frames_since_detection(&s.id) {
                s.init_source = SOURCE_TRACK;
                s.frames_since_detection = n;
            }
        }
    }
}

/// Replaces the frame's NoDetection failure of `id` by another outcome (or adds it).
fn replace_failure(frame: &mut Frame, id: &str, class: &str, code: StatusCode, reason: String) {
    frame.failures.retain(|f| !(f.id == id && f.code == StatusCode::NoDetection));
    frame.failures.push(Failure { id: id.to_string(), class: class.to_string(), code, reason });
}
