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
//!
//! A seeded pose's centre is first carried by the object's motion since the frame it was
//! refined in, measured by aligning the id's previous cloud onto its current one
//! ([`motion`]); the network's steps then start from there, numbered after the
//! detection's ([`RefineOptions::first_step`]), so they take the later steps' gains: a
//! tracked cloud is nearly the same evidence the detection's steps already used.

pub mod motion;

use crate::frame::{Failure, Frame, FrameOutput};
use crate::geometry::PoseEstimate;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::SOURCE_TRACK;
use crate::msgs::pointcloud::decode_xyz;
use crate::geometry::Camera;
use crate::refine::{Detection, PoseRefiner, RefineError, RefineOptions, Refinement};
use crate::status::StatusCode;
use motion::{scene_motions, strided, Carry, CloudPair, KEPT_POINTS};
use nalgebra::Point3;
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
    /// Refinement steps of a cloud seeded from its track. One step from the last refined
    /// pose is GeoReF's tracking step; more drift, where the model's fixed point is off
    /// (docs/training.md), and cost as much again each (README, "Tracking").
    pub iterations: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig { max_age: Duration::from_millis(500), min_fit: 0.25, iterations: 1 }
    }
}

#[derive(Debug, Clone)]
struct Track {
    class: String,
    estimate: PoseEstimate,
    /// A subset of the cloud `estimate` was refined on (at most [`KEPT_POINTS`]).
    points: Vec<Point3<f32>>,
    stamp: Time,
    score: f64,
    frames_since_detection: u32,
}

/// `estimate` moved by the object's motion in the camera frame: its centre always, its
/// rotation only by the scene's shared motion. One object's own alignment cannot see a
/// near-symmetric body turn about its axis, and carrying its rotation cost mugs and
/// cameras 5° (docs/training.md, "Session 16").
fn carried(estimate: &PoseEstimate, carry: &Carry) -> PoseEstimate {
    let (own, rotation) = match carry {
        Carry::Scene { scene, own } => (own, scene.rotation * estimate.rotation),
        Carry::Own(own) => (own, estimate.rotation),
    };
    PoseEstimate { translation: own.rotation * estimate.translation + own.translation, rotation, size: estimate.size }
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

    /// Refines a frame's detections after [`Tracker::seed`]: the frame's own with
    /// `options.iterations` steps, the clouds seeded from tracks with
    /// [`TrackerConfig::iterations`], each group in network calls of at most `max_batch`
    /// (the sampling seed of a detection is its index within its call, so the node and
    /// `georef replay` must split alike). Results come in the detections' order.
    pub fn refine<R: PoseRefiner + ?Sized>(
        &self,
        refiner: &R,
        camera: &Camera,
        detections: &[Detection],
        plan: &TrackPlan,
        options: &RefineOptions,
        max_batch: usize,
    ) -> Vec<Result<Refinement, RefineError>> {
        // Seeded detections come after the frame's own.
        let own = detections.iter().position(|d| plan.tracked.contains_key(&d.id)).unwrap_or(detections.len());
        // A tracked cloud's steps continue the chain its detection's steps began.
        let tracked = RefineOptions {
            iterations: self.config.iterations,
            first_step: options.first_step.saturating_add(options.iterations),
            ..*options
        };
        let mut out = Vec::with_capacity(detections.len());
        for (group, opts) in [(&detections[..own], options), (&detections[own..], &tracked)] {
            for chunk in group.chunks(max_batch.max(1)) {
                out.extend(refiner.refine_batch(camera, chunk, opts));
            }
        }
        out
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
        // (id, its cloud's points) of every id refined from its track this frame.
        let mut candidates = Vec::new();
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
                Ok(points) => candidates.push((id, points)),
                Err(e) => replace_failure(frame, &id, &track.class, StatusCode::MalformedCloud, e.to_string()),
            }
        }
        let pairs: Vec<CloudPair> =
            candidates.iter().map(|(id, points)| (self.tracks[id].points.as_slice(), points.as_slice())).collect();
        let carries = scene_motions(&pairs);
        let mut seeded = Vec::new();
        for ((id, points), carry) in candidates.into_iter().zip(carries) {
            let track = &self.tracks[&id];
            let initial = carry.map_or(track.estimate, |c| carried(&track.estimate, &c));
            seeded.push((Detection { id, class: track.class.clone(), initial, points }, track.score));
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
    /// the results, and turns a tracked refinement whose final fit is under the
    /// threshold into a [`StatusCode::TrackLost`] error.
    pub fn update(&mut self, frame: &Frame, plan: &TrackPlan, results: &mut [Result<Refinement, RefineError>]) {
        for (i, (det, result)) in frame.detections.iter().zip(results.iter_mut()).enumerate() {
            let Ok(r) = result else { continue };
            let Some(&last) = r.trajectory.last() else { continue };
            let tracked = plan.frames_since_detection(&det.id);
            let f = r.fit.last().map_or(0.0, |f| f64::from(f.inlier_fraction));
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
                    estimate: last,
                    points: strided(&det.points, KEPT_POINTS),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Camera, Category};
    use crate::msgs::georef_msgs::{ObjectCloud, SOURCE_DETECTION};
    use crate::msgs::pointcloud::encode_xyz;
    use crate::msgs::std_msgs::Header;
    use crate::refine::Fit;
    use nalgebra::{Matrix3, Point3, Vector3};

    fn header(ms: u64) -> Header {
        Header { stamp: Time::from_nanos(1_000_000_000_000 + ms * 1_000_000), frame_id: "cam".into() }
    }

    fn estimate(x: f64) -> PoseEstimate {
        PoseEstimate { rotation: Matrix3::identity(), translation: Vector3::new(x, 0.0, 0.7), size: Vector3::new(0.1, 0.1, 0.1) }
    }

    fn cloud(ms: u64, id: &str) -> ObjectCloud {
        ObjectCloud { id: id.into(), cloud: encode_xyz(header(ms), &[Point3::new(0.0f32, 0.0, 0.7); 4]) }
    }

    /// A paired frame at `ms` with detections `dets` (id, x) and clouds without
    /// detection `clouds`, as the pairer makes it.
    fn frame(ms: u64, dets: &[(&str, f64)], clouds: &[&str]) -> Frame {
        Frame {
            header: header(ms),
            camera: Some(Camera::REAL275),
            detections: dets
                .iter()
                .map(|(id, x)| Detection {
                    id: id.to_string(),
                    class: "mug".into(),
                    initial: estimate(*x),
                    points: vec![Point3::new(0.0, 0.0, 0.7); 4],
                })
                .collect(),
            scores: vec![0.9; dets.len()],
            failures: clouds
                .iter()
                .map(|id| Failure { id: id.to_string(), class: String::new(), code: StatusCode::NoDetection, reason: "no detection".into() })
                .collect(),
            unmatched_clouds: Some(clouds.iter().map(|id| cloud(ms, id)).collect()),
        }
    }

    /// The refiner's stand-in: moves every detection by +1 mm in x, with this fit.
    fn refine(frame: &Frame, fit: f32) -> Vec<Result<Refinement, RefineError>> {
        frame
            .detections
            .iter()
            .map(|d| {
                let mut next = d.initial;
                next.translation.x += 0.001;
                Ok(Refinement {
                    id: d.id.clone(),
                    category: Category::Mug,
                    trajectory: vec![d.initial, next],
                    fit: vec![Fit { inlier_fraction: fit, mean_distance_m: 0.004 }; 2],
                    points_in: d.points.len(),
                    points_dropped: 0,
                })
            })
            .collect()
    }

    /// Runs one frame through seed → refine → update → outputs.
    fn step(t: &mut Tracker, mut f: Frame, fit: f32) -> (Frame, FrameOutput) {
        let plan = t.seed(&mut f);
        let mut results = refine(&f, fit);
        t.update(&f, &plan, &mut results);
        let mut out = crate::frame::frame_outputs(&f, &results, Duration::ZERO);
        Tracker::annotate(&plan, &mut out);
        (f, out)
    }

    fn status<'a>(out: &'a FrameOutput, id: &str) -> &'a crate::msgs::georef_msgs::RefinementStatus {
        out.statuses.iter().find(|s| s.id == id).unwrap_or_else(|| panic!("no status for {id}: {:?}", out.statuses))
    }

    #[test]
    fn a_track_is_refined_from_its_last_pose_lost_with_its_cloud_and_reseeded() {
        let mut t = Tracker::new(TrackerConfig { max_age: Duration::from_millis(100), min_fit: 0.5, iterations: 1 });
        let (_, out) = step(&mut t, frame(0, &[("a", 0.10), ("b", -0.1)], &[]), 0.9);
        assert_eq!(status(&out, "a").init_source, SOURCE_DETECTION);
        assert_eq!(t.len(), 2);
        // Frame 1: no detections; both clouds are refined from the tracks.
        let (f, out) = step(&mut t, frame(33, &[], &["a", "b"]), 0.9);
        assert_eq!(f.detections.len(), 2);
        assert!((f.detections[0].initial.translation.x - 0.101).abs() < 1e-12, "seeded from the refined pose");
        assert!(f.failures.is_empty(), "{:?}", f.failures);
        let a = status(&out, "a");
        assert_eq!((a.code, a.init_source, a.frames_since_detection), (0, SOURCE_TRACK, 1));
        assert_eq!(out.refined.detections.len(), 2);
        assert_eq!(out.refined.detections[0].results[0].hypothesis.score, 0.9);
        assert!((a.fit_inlier_fraction - 0.9).abs() < 1e-6 && (a.fit_mean_distance_m - 0.004).abs() < 1e-9);
        // Frame 2: b's cloud is gone: b is lost, a goes on.
        let (_, out) = step(&mut t, frame(66, &[], &["a"]), 0.9);
        assert_eq!(status(&out, "a").frames_since_detection, 2);
        let b = status(&out, "b");
        assert_eq!((b.code, b.init_source, b.frames_since_detection), (StatusCode::TrackLost as u8, SOURCE_TRACK, 2));
        assert!(b.reason.contains("no longer in the frame"), "{}", b.reason);
        assert_eq!(t.len(), 1);
        // Frame 3: b's cloud is back but it has no track: an ordinary orphan cloud.
        let (_, out) = step(&mut t, frame(99, &[], &["a", "b"]), 0.9);
        assert_eq!(status(&out, "b").code, StatusCode::NoDetection as u8);
        // Frame 4: a detection re-seeds b (and restarts a).
        let (f, out) = step(&mut t, frame(132, &[("b", -0.2), ("a", 0.3)], &[]), 0.9);
        assert_eq!(f.detections.len(), 2);
        for id in ["a", "b"] {
            let s = status(&out, id);
            assert_eq!((s.code, s.init_source, s.frames_since_detection), (0, SOURCE_DETECTION, 0));
        }
        let (f, _) = step(&mut t, frame(165, &[], &["a", "b"]), 0.9);
        let b = f.detections.iter().find(|d| d.id == "b").unwrap();
        assert!((b.initial.translation.x + 0.199).abs() < 1e-12, "re-seeded from the new detection's refinement");
    }

    #[test]
    fn tracks_age_out_and_end_on_a_poor_fit() {
        let mut t = Tracker::new(TrackerConfig { max_age: Duration::from_millis(100), min_fit: 0.5, iterations: 1 });
        step(&mut t, frame(0, &[("a", 0.0), ("b", 0.1)], &[]), 0.9);
        // An incomplete frame moves nothing.
        let mut incomplete = frame(33, &[], &[]);
        incomplete.unmatched_clouds = None;
        let (_, out) = step(&mut t, incomplete, 0.9);
        assert!(out.statuses.is_empty());
        assert_eq!(t.len(), 2);
        // 150 ms later: too old.
        let (f, out) = step(&mut t, frame(150, &[], &["a", "b"]), 0.9);
        assert!(f.detections.is_empty());
        for id in ["a", "b"] {
            let s = status(&out, id);
            assert_eq!(s.code, StatusCode::TrackLost as u8);
            assert!(s.reason.contains("aged out"), "{}", s.reason);
        }
        assert!(t.is_empty());
        // A poor fit on a detection publishes it but starts no track...
        let (_, out) = step(&mut t, frame(200, &[("a", 0.0)], &[]), 0.2);
        assert_eq!(status(&out, "a").code, 0);
        assert!(t.is_empty());
        // ...and on a tracked refinement reports the track lost instead of publishing it.
        step(&mut t, frame(233, &[("a", 0.0)], &[]), 0.9);
        let (_, out) = step(&mut t, frame(266, &[], &["a"]), 0.2);
        let a = status(&out, "a");
        assert_eq!((a.code, a.init_source, a.frames_since_detection), (StatusCode::TrackLost as u8, SOURCE_TRACK, 1));
        assert!(a.reason.contains("under the threshold"), "{}", a.reason);
        assert!(out.refined.detections.is_empty());
        assert!(t.is_empty());
    }

    #[test]
    fn a_failed_detection_keeps_the_track_and_a_malformed_cloud_lets_it_age() {
        let mut t = Tracker::new(TrackerConfig::default());
        step(&mut t, frame(0, &[("a", 0.0)], &[]), 0.9);
        let mut f = frame(33, &[], &[]);
        f.failures.push(Failure { id: "a".into(), class: "mug".into(), code: StatusCode::BadPose, reason: "nan".into() });
        let (_, out) = step(&mut t, f, 0.9);
        assert_eq!(out.statuses.len(), 1);
        assert_eq!(status(&out, "a").code, StatusCode::BadPose as u8);
        assert_eq!(t.len(), 1);
        let mut f = frame(66, &[], &["a"]);
        f.unmatched_clouds.as_mut().unwrap()[0].cloud.data.truncate(3);
        let (_, out) = step(&mut t, f, 0.9);
        let a = status(&out, "a");
        assert_eq!((a.code, a.init_source), (StatusCode::MalformedCloud as u8, SOURCE_TRACK));
        assert_eq!(t.len(), 1);
        let (f, _) = step(&mut t, frame(99, &[], &["a"]), 0.9);
        assert_eq!(f.detections.len(), 1, "still tracked from the frame-0 pose");
    }

    /// A box corner's three faces around `centre`, as a depth camera sees them.
    fn corner(centre: Vector3<f32>) -> Vec<Point3<f32>> {
        let mut v = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                let (a, b) = (i as f32 * 0.008 - 0.04, j as f32 * 0.008 - 0.04);
                for p in [Vector3::new(a, b, -0.04), Vector3::new(-0.04, a, b), Vector3::new(a, -0.04, b)] {
                    v.push(Point3::from(centre + p));
                }
            }
        }
        v
    }

    #[test]
    fn a_seed_is_carried_by_its_clouds_motion() {
        let mut t = Tracker::new(TrackerConfig::default());
        let mut f = frame(0, &[("a", 0.0)], &[]);
        f.detections[0].points = corner(Vector3::new(0.0, 0.0, 0.7));
        step(&mut t, f, 0.9);
        // The next frame's cloud is 1 cm to the right and 5 mm nearer.
        let mut f = frame(33, &[], &["a"]);
        f.unmatched_clouds.as_mut().unwrap()[0].cloud = encode_xyz(header(33), &corner(Vector3::new(0.01, 0.0, 0.695)));
        let plan = t.seed(&mut f);
        let seeded = f.detections[0].initial.translation - estimate(0.001).translation;
        assert!((seeded - Vector3::new(0.01, 0.0, -0.005)).norm() < 5e-4, "{seeded:?}");
        assert_eq!(f.detections[0].initial.rotation, Matrix3::identity(), "a lone object's rotation is left to the network");
        assert_eq!(plan.frames_since_detection("a"), Some(1));
    }

    #[test]
    fn seeds_of_objects_that_moved_together_turn_with_the_scene() {
        let mut t = Tracker::new(TrackerConfig::default());
        let centres = [Vector3::new(-0.1f32, 0.0, 0.7), Vector3::new(0.12, 0.05, 0.8)];
        let mut f = frame(0, &[("a", -0.1), ("b", 0.12)], &[]);
        for (d, c) in f.detections.iter_mut().zip(centres) {
            d.points = corner(c);
        }
        step(&mut t, f, 0.9);
        // The camera turns by 2° about its y axis and moves 5 mm sideways.
        let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 2f64.to_radians()).into_inner();
        let moved = |p: &Point3<f32>| Point3::from((turn * p.coords.cast::<f64>() + Vector3::new(0.005, 0.0, 0.0)).cast::<f32>());
        let mut f = frame(33, &[], &["a", "b"]);
        for (c, centre) in f.unmatched_clouds.as_mut().unwrap().iter_mut().zip(centres) {
            c.cloud = encode_xyz(header(33), &corner(centre).iter().map(moved).collect::<Vec<_>>());
        }
        t.seed(&mut f);
        for d in &f.detections {
            let err = (((turn.transpose() * d.initial.rotation).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(err < 0.2, "{}: the seed's rotation is {err}° off the scene's turn", d.id);
        }
    }

    /// Records the options of every call.
    struct Recorder(std::sync::Mutex<Vec<RefineOptions>>);
    impl PoseRefiner for Recorder {
        fn name(&self) -> &str {
            "recorder"
        }
        fn refine_batch(&self, _: &Camera, d: &[Detection], o: &RefineOptions) -> Vec<Result<Refinement, RefineError>> {
            self.0.lock().unwrap().push(*o);
            d.iter().map(|d| Err(RefineError { id: d.id.clone(), code: StatusCode::Internal, reason: String::new() })).collect()
        }
    }

    #[test]
    fn tracked_clouds_continue_the_detections_step_numbering() {
        let mut t = Tracker::new(TrackerConfig { iterations: 2, ..TrackerConfig::default() });
        step(&mut t, frame(0, &[("a", 0.0)], &[]), 0.9);
        let mut f = frame(33, &[("b", 0.1)], &["a"]);
        let plan = t.seed(&mut f);
        let rec = Recorder(Default::default());
        let options = RefineOptions { iterations: 4, seed: 5, first_step: 1 };
        t.refine(&rec, &Camera::REAL275, &f.detections, &plan, &options, 16);
        let calls = rec.0.into_inner().unwrap();
        assert_eq!(calls, [options, RefineOptions { iterations: 2, seed: 5, first_step: 5 }]);
    }
}
