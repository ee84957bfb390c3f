//! Pairing camera_info, object clouds and detections into [`Frame`]s by header stamp.
//!
//! The pairer is clock-free: the caller passes each message's arrival time (any
//! monotonic clock, as a [`Duration`] since an epoch of its choice) and drives the
//! pairing timeout through [`Pairer::expire`]. Arrival decides both expiry and
//! eviction, so a stamp from the far past or future only ever expires itself.

use super::parse_detection;
use crate::geometry::Camera;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray};
use crate::msgs::pointcloud::decode_xyz;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::Header;
use crate::msgs::vision_msgs::Detection3DArray;
use crate::refine::Detection;
use crate::status::StatusCode;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::time::Duration;

/// Why one detection (or orphan cloud) of a frame was not handed to the refiner.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// The detection id, or the cloud's id for a cloud without detection.
    pub id: String,
    /// The class as received (empty when there was no detection).
    pub class: String,
    /// The outcome.
    pub code: StatusCode,
    /// What exactly was wrong.
    pub reason: String,
}

/// One frame, ready for [`crate::refine::PoseRefiner::refine_batch`].
#[derive(Debug, Clone)]
pub struct Frame {
    /// The frame's header (the Detection3DArray's, or the clouds' when detections never came).
    pub header: Header,
    /// The intrinsics of the latest valid camera_info; `None` when there was none, in
    /// which case every detection is in `failures` with [`StatusCode::NoCameraInfo`].
    pub camera: Option<Camera>,
    /// The detections to refine, each with its decoded cloud.
    pub detections: Vec<Detection>,
    /// The detections' scores, aligned with `detections`.
    pub scores: Vec<f64>,
    /// Everything of the frame that cannot be refined.
    pub failures: Vec<Failure>,
    /// A paired frame's clouds without detection, undecoded (tracking refines them from
    /// their id's track, [`crate::track`]); `None` for the remains of an incomplete frame.
    pub unmatched_clouds: Option<Vec<ObjectCloud>>,
}

impl Frame {
    /// The frame with every detection turned into a failure with `code` (e.g. the
    /// node's [`StatusCode::Dropped`] under overload), so it still gets its statuses.
    pub fn into_failed(mut self, code: StatusCode, reason: &str) -> Frame {
        let failed = self.detections.drain(..).map(|d| Failure {
            id: d.id,
            class: d.class,
            code,
            reason: reason.to_string(),
        });
        let mut failures: Vec<Failure> = failed.collect();
        failures.append(&mut self.failures);
        self.scores.clear();
        Frame { failures, ..self }
    }
}

#[derive(Debug)]
struct Pending {
    detections: Option<Detection3DArray>,
    clouds: Option<ObjectCloudArray>,
    /// When the half now waiting arrived (a superseded half's replacement starts anew).
    arrived: Duration,
    /// Arrival order, for evicting the longest-waiting entry when the buffer is full.
    order: u64,
}

impl Pending {
    fn is_complete(&self) -> bool {
        self.detections.is_some() && self.clouds.is_some()
    }
}

/// Pairs the input streams into [`Frame`]s, with a bounded number of incomplete frames.
///
/// Feed messages in any order; a frame comes out as soon as both its detections and its
/// clouds are in. Incomplete frames leave through [`Pairer::expire`] (the node's pairing
/// timeout, status [`StatusCode::Timeout`]), through [`Pairer::finish`] (end of input,
/// [`StatusCode::NoCloud`] / [`StatusCode::NoDetection`]) or, when more than
/// `max_pending` are waiting, longest-waiting first as timeouts — so memory stays
/// bounded whatever arrives.
#[derive(Debug)]
pub struct Pairer {
    max_pending: usize,
    camera: Option<Result<Camera, String>>,
    pending: BTreeMap<Time, Pending>,
    arrivals: u64,
}

impl Pairer {
    /// A pairer holding at most `max_pending` incomplete frames (at least 1).
    pub fn new(max_pending: usize) -> Self {
        Pairer {
            max_pending: max_pending.max(1),
            camera: None,
            pending: BTreeMap::new(),
            arrivals: 0,
        }
    }

    /// Records the latest camera_info (an unusable one makes later frames fail with
    /// [`StatusCode::NoCameraInfo`] and its reason); returns the complete frames that
    /// were held for the first camera_info, in stamp order.
    ///
    /// Until a first camera_info arrives, complete frames wait like incomplete ones:
    /// camera_info and the frames travel on different topics, so at start-up the first
    /// frame can overtake the camera_info published before it.
    pub fn push_camera_info(&mut self, info: &CameraInfo) -> Vec<Frame> {
        let first = self.camera.is_none();
        self.camera = Some(info.camera());
        if !first {
            return Vec::new();
        }
        let (held, waiting): (BTreeMap<Time, Pending>, _) =
            std::mem::take(&mut self.pending).into_iter().partition(|(_, p)| p.is_complete());
        self.pending = waiting;
        held.into_values().map(|p| self.pair_complete(p)).collect()
    }

    /// Adds a frame's detections; returns the frames this completes or evicts. For
    /// callers without a clock (a bag read in order, nothing ever expired).
    pub fn push_detections(&mut self, msg: Detection3DArray) -> Vec<Frame> {
        self.push_detections_at(msg, Duration::ZERO)
    }

    /// Adds a frame's detections that arrived at `arrived`; returns the frames this
    /// completes or evicts.
    pub fn push_detections_at(&mut self, msg: Detection3DArray, arrived: Duration) -> Vec<Frame> {
        let stamp = msg.header.stamp;
        let order = self.next_order();
        let entry = self.pending.entry(stamp).or_insert(Pending { detections: None, clouds: None, arrived, order });
        if entry.detections.is_some() {
            // A second array with the same stamp: the earlier one is superseded; its
            // detections are reported rather than silently lost, and the new one
            // waits its own full pairing time.
            let old = entry.detections.replace(msg).expect("checked");
            (entry.arrived, entry.order) = (arrived, order);
            let mut out = self.complete_or_evict(stamp);
            out.insert(
                0,
                self.orphan_detections(
                    old,
                    StatusCode::Timeout,
                    "superseded by another Detection3DArray with the same stamp",
                ),
            );
            return out;
        }
        entry.detections = Some(msg);
        self.complete_or_evict(stamp)
    }

    /// Adds a frame's object clouds; returns the frames this completes or evicts. For
    /// callers without a clock, as [`Pairer::push_detections`].
    pub fn push_clouds(&mut self, msg: ObjectCloudArray) -> Vec<Frame> {
        self.push_clouds_at(msg, Duration::ZERO)
    }

    /// Adds a frame's object clouds that arrived at `arrived`; returns the frames this
    /// completes or evicts.
    pub fn push_clouds_at(&mut self, msg: ObjectCloudArray, arrived: Duration) -> Vec<Frame> {
        let stamp = msg.header.stamp;
        let order = self.next_order();
        let entry = self.pending.entry(stamp).or_insert(Pending { detections: None, clouds: None, arrived, order });
        if entry.clouds.is_some() {
            let old = entry.clouds.replace(msg).expect("checked");
            (entry.arrived, entry.order) = (arrived, order);
            let mut out = self.complete_or_evict(stamp);
            out.insert(
                0,
                orphan_clouds(
                    old,
                    StatusCode::Timeout,
                    "superseded by another ObjectCloudArray with the same stamp",
                ),
            );
            return out;
        }
        entry.clouds = Some(msg);
        self.complete_or_evict(stamp)
    }

    /// When the half of frame `stamp` that is waiting arrived, if one is (the start
    /// of that frame's latency once its other half comes).
    pub fn waiting_since(&self, stamp: &Time) -> Option<Duration> {
        self.pending.get(stamp).map(|p| p.arrived)
    }

    fn next_order(&mut self) -> u64 {
        self.arrivals += 1;
        self.arrivals
    }

    /// Incomplete frames waiting.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Gives up on frames whose waiting half arrived before `arrived_before` (the clock
    /// of the `_at` pushes), whatever their stamps, in stamp order: an incomplete frame's
    /// detections and clouds come back as [`StatusCode::Timeout`] failures, a complete
    /// one still waiting for the first camera_info as [`StatusCode::NoCameraInfo`].
    pub fn expire(&mut self, arrived_before: Duration) -> Vec<Frame> {
        let stamps: Vec<Time> = self.pending.iter().filter(|(_, p)| p.arrived < arrived_before).map(|(s, _)| *s).collect();
        let old: Vec<Pending> = stamps.iter().filter_map(|s| self.pending.remove(s)).collect();
        old.into_iter()
            .map(|p| {
                self.incomplete(
                    p,
                    StatusCode::Timeout,
                    "the frame's other half did not arrive within the pairing wait",
                )
            })
            .collect()
    }

    /// Ends the input: every incomplete frame comes back with its detections as
    /// [`StatusCode::NoCloud`] and its clouds as [`StatusCode::NoDetection`], every
    /// complete one (no camera_info ever came) as [`StatusCode::NoCameraInfo`].
    pub fn finish(&mut self) -> Vec<Frame> {
        let old = std::mem::take(&mut self.pending);
        old.into_values()
            .map(|p| self.incomplete(p, StatusCode::NoCloud, ""))
            .collect()
    }

    fn complete_or_evict(&mut self, stamp: Time) -> Vec<Frame> {
        let mut out = Vec::new();
        // Without any camera_info yet, a complete frame waits for it (see
        // `push_camera_info`) under the same timeout and buffer bound.
        if self.camera.is_some() && self.pending.get(&stamp).is_some_and(Pending::is_complete) {
            let p = self.pending.remove(&stamp).expect("present");
            out.push(self.pair_complete(p));
        }
        while self.pending.len() > self.max_pending {
            let oldest = self.pending.iter().min_by_key(|(_, p)| p.order).map(|(s, _)| *s).expect("non-empty");
            let p = self.pending.remove(&oldest).expect("present");
            let reason = format!(
                "pairing buffer full ({} incomplete frames)",
                self.max_pending
            );
            out.push(self.incomplete(p, StatusCode::Timeout, &reason));
        }
        out
    }

    fn pair_complete(&self, p: Pending) -> Frame {
        self.pair(p.detections.expect("complete"), p.clouds.expect("complete"))
    }

    /// A frame given up on. With one half, `code` Timeout applies to it; otherwise the
    /// end-of-input codes (NoCloud for detections, NoDetection for clouds) apply. With
    /// both (held for the first camera_info) it is paired, without a camera.
    fn incomplete(&self, p: Pending, code: StatusCode, reason: &str) -> Frame {
        if p.is_complete() {
            // Held for a camera_info that never came: pairing reports it per detection.
            return self.pair_complete(p);
        }
        match (p.detections, p.clouds) {
            (Some(d), _) => {
                let reason = if code == StatusCode::Timeout {
                    reason.to_string()
                } else {
                    format!(
                        "no ObjectCloudArray with stamp {}",
                        fmt_stamp(&d.header.stamp)
                    )
                };
                self.orphan_detections(d, code, &reason)
            }
            (None, Some(c)) => {
                let (code, reason) = if code == StatusCode::Timeout {
                    (code, reason.to_string())
                } else {
                    (
                        StatusCode::NoDetection,
                        format!(
                            "no Detection3DArray with stamp {}",
                            fmt_stamp(&c.header.stamp)
                        ),
                    )
                };
                orphan_clouds(c, code, &reason)
            }
            (None, None) => Frame {
                header: Header::default(),
                camera: None,
                detections: vec![],
                scores: vec![],
                failures: vec![],
                unmatched_clouds: None,
            },
        }
    }

    fn orphan_detections(&self, d: Detection3DArray, code: StatusCode, reason: &str) -> Frame {
        let failures = d
            .detections
            .iter()
            .map(|det| Failure {
                id: det.id.clone(),
                class: det
                    .results
                    .first()
                    .map(|r| r.hypothesis.class_id.clone())
                    .unwrap_or_default(),
                code,
                reason: reason.to_string(),
            })
            .collect();
        Frame {
            header: d.header,
            camera: self.camera(),
            detections: vec![],
            scores: vec![],
            failures,
            unmatched_clouds: None,
        }
    }

    fn camera(&self) -> Option<Camera> {
        self.camera.as_ref().and_then(|c| c.as_ref().ok().copied())
    }

    fn pair(&self, dets: Detection3DArray, clouds: ObjectCloudArray) -> Frame {
        let mut frame = Frame {
            header: dets.header.clone(),
            camera: self.camera(),
            detections: vec![],
            scores: vec![],
            failures: vec![],
            unmatched_clouds: None,
        };
        let mut by_id: HashMap<&str, usize> = HashMap::new();
        for (i, c) in clouds.clouds.iter().enumerate() {
            if by_id.insert(c.id.as_str(), i).is_some() {
                frame.failures.push(Failure {
                    id: c.id.clone(),
                    class: String::new(),
                    code: StatusCode::NoDetection,
                    reason: "duplicate cloud id in ObjectCloudArray; the last one is used".into(),
                });
            }
        }
        let no_camera = match &self.camera {
            None => Some("no camera_info received (a frame waits for the first one within the pairing wait)".to_string()),
            Some(Err(reason)) => Some(reason.clone()),
            Some(Ok(_)) => None,
        };
        for det in &dets.detections {
            let class = det
                .results
                .first()
                .map(|r| r.hypothesis.class_id.clone())
                .unwrap_or_default();
            let fail = |code, reason: String| Failure {
                id: det.id.clone(),
                class: class.clone(),
                code,
                reason,
            };
            let Some(&ci) = by_id.get(det.id.as_str()) else {
                frame.failures.push(fail(
                    StatusCode::NoCloud,
                    format!(
                        "no cloud with id {:?} in the frame's ObjectCloudArray",
                        det.id
                    ),
                ));
                continue;
            };
            if let Some(reason) = &no_camera {
                frame
                    .failures
                    .push(fail(StatusCode::NoCameraInfo, reason.clone()));
                continue;
            }
            let parsed = match parse_detection(det) {
                Ok(p) => p,
                Err(f) => {
                    frame.failures.push(f);
                    continue;
                }
            };
            match decode_xyz(&clouds.clouds[ci].cloud) {
                Ok(points) => {
                    frame.detections.push(Detection {
                        id: parsed.id,
                        class: parsed.class,
                        initial: parsed.estimate,
                        points,
                    });
                    frame.scores.push(parsed.score);
                }
                Err(e) => frame
                    .failures
                    .push(fail(StatusCode::MalformedCloud, e.to_string())),
            }
        }
        let det_ids: HashSet<&str> = dets.detections.iter().map(|d| d.id.as_str()).collect();
        let mut reported = HashSet::new();
        for c in &clouds.clouds {
            if !det_ids.contains(c.id.as_str()) && reported.insert(c.id.as_str()) {
                frame.failures.push(Failure {
                    id: c.id.clone(),
                    class: String::new(),
                    code: StatusCode::NoDetection,
                    reason: format!(
                        "no detection with id {:?} in the frame's Detection3DArray",
                        c.id
                    ),
                });
            }
        }
        frame.unmatched_clouds = Some(
            clouds
                .clouds
                .into_iter()
                .filter(|c| !det_ids.contains(c.id.as_str()))
                .collect(),
        );
        frame
    }
}

fn orphan_clouds(c: ObjectCloudArray, code: StatusCode, reason: &str) -> Frame {
    let failures = c
        .clouds
        .iter()
        .map(|cl| Failure {
            id: cl.id.clone(),
            class: String::new(),
            code,
            reason: reason.to_string(),
        })
        .collect();
    Frame {
        header: c.header,
        camera: None,
        detections: vec![],
        scores: vec![],
        failures,
        unmatched_clouds: None,
    }
}

fn fmt_stamp(t: &Time) -> String {
    format!("{}.{:09}", t.sec, t.nanosec)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::test_util::{clouds, codes, dets, est, info};

    #[test]
    fn pairs_by_stamp_then_id_in_any_order() {
        let mut p = Pairer::new(8);
        p.push_camera_info(&info());
        assert!(p.push_clouds(clouds(2, &["b", "a"])).is_empty());
        assert!(p.push_detections(dets(1, &["x"])).is_empty());
        let out = p.push_detections(dets(2, &["a", "b"]));
        assert_eq!(out.len(), 1);
        let f = &out[0];
        assert_eq!(f.header.stamp.sec, 2);
        assert_eq!(f.camera, Some(Camera::REAL275));
        let ids: Vec<&str> = f.detections.iter().map(|d| d.id.as_str()).collect();
        assert_eq!(ids, ["a", "b"]);
        assert_eq!(f.scores, vec![0.8, 0.8]);
        assert!((f.detections[0].initial.translation - est().translation).norm() < 1e-12);
        assert_eq!(f.detections[0].points.len(), 3);
        assert!(f.failures.is_empty());
        assert_eq!(p.pending(), 1);
        let rest = p.finish();
        assert_eq!(
            codes(&rest[0]),
            vec![("x".to_string(), StatusCode::NoCloud)]
        );
        assert!(rest[0].failures[0]
            .reason
            .contains("no ObjectCloudArray with stamp 1."));
    }

    #[test]
    fn per_detection_failures() {
        let mut p = Pairer::new(8);
        p.push_camera_info(&info());
        let mut c = clouds(3, &["ok", "bad", "orphan"]);
        c.clouds[1].cloud.data.truncate(5);
        p.push_clouds(c);
        let mut d = dets(3, &["ok", "bad", "lonely", "nopose"]);
        d.detections[3].results[0].pose.pose.orientation = crate::msgs::geometry_msgs::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        let mut c2 = p.push_detections(d);
        let f = c2.pop().unwrap();
        assert_eq!(f.detections.len(), 1);
        assert_eq!(
            codes(&f),
            vec![
                ("bad".to_string(), StatusCode::MalformedCloud),
                ("lonely".to_string(), StatusCode::NoCloud),
                ("nopose".to_string(), StatusCode::NoCloud),
                ("orphan".to_string(), StatusCode::NoDetection),
            ]
        );
        assert!(
            f.failures[0].reason.contains("needs 36 bytes"),
            "{}",
            f.failures[0].reason
        );
        // The cloud without detection stays for tracking, undecoded.
        let unmatched: Vec<&str> = f.unmatched_clouds.as_ref().unwrap().iter().map(|c| c.id.as_str()).collect();
        assert_eq!(unmatched, ["orphan"]);
    }

    #[test]
    fn complete_frames_wait_for_the_first_camera_info() {
        let mut p = Pairer::new(8);
        p.push_clouds_at(clouds(2, &["a"]), ms(0));
        assert!(p.push_detections_at(dets(2, &["a"]), ms(10)).is_empty());
        p.push_detections_at(dets(1, &["a"]), ms(20));
        assert!(p.push_clouds_at(clouds(1, &["a"]), ms(30)).is_empty());
        p.push_clouds_at(clouds(3, &["a"]), ms(40));
        assert_eq!(p.pending(), 3);
        // The first camera_info releases the complete frames, in stamp order; the
        // incomplete one keeps waiting for its detections.
        let out = p.push_camera_info(&info());
        let stamps: Vec<i32> = out.iter().map(|f| f.header.stamp.sec).collect();
        assert_eq!(stamps, [1, 2]);
        assert!(out.iter().all(|f| f.camera == Some(Camera::REAL275) && f.detections.len() == 1));
        assert_eq!(p.pending(), 1);
        // From then on frames pair at once, and later camera_infos release nothing.
        assert_eq!(p.push_detections_at(dets(3, &["a"]), ms(50)).len(), 1);
        assert!(p.push_camera_info(&info()).is_empty());
    }

    #[test]
    fn a_frame_held_for_camera_info_times_out_as_no_camera_info() {
        let mut p = Pairer::new(8);
        p.push_clouds_at(clouds(1, &["a"]), ms(0));
        p.push_detections_at(dets(1, &["a"]), ms(10));
        assert!(p.expire(ms(0)).is_empty());
        let out = p.expire(ms(100));
        assert_eq!(codes(&out[0]), vec![("a".to_string(), StatusCode::NoCameraInfo)]);
        assert!(out[0].failures[0].reason.contains("no camera_info"), "{}", out[0].failures[0].reason);
        assert_eq!(p.pending(), 0);
    }

    #[test]
    fn bad_pose_and_missing_camera() {
        let mut p = Pairer::new(8);
        p.push_clouds(clouds(1, &["a", "b"]));
        assert!(p.push_detections(dets(1, &["a"])).is_empty(), "held for the first camera_info");
        let out = p.finish();
        assert_eq!(
            codes(&out[0]),
            vec![
                ("a".to_string(), StatusCode::NoCameraInfo),
                ("b".to_string(), StatusCode::NoDetection)
            ]
        );
        let mut bad = info();
        bad.k[0] = 0.0;
        assert!(p.push_camera_info(&bad).is_empty());
        p.push_clouds(clouds(2, &["a"]));
        let out = p.push_detections(dets(2, &["a"]));
        assert!(out[0].failures[0].reason.contains("focal"));
        p.push_camera_info(&info());
        p.push_clouds(clouds(3, &["a"]));
        let mut d = dets(3, &["a"]);
        d.detections[0].results[0].pose.pose.orientation.w = f64::NAN;
        let out = p.push_detections(d);
        assert_eq!(codes(&out[0]), vec![("a".to_string(), StatusCode::BadPose)]);
        let mut d = dets(4, &["a"]);
        d.detections[0].results.clear();
        p.push_clouds(clouds(4, &["a"]));
        let out = p.push_detections(d);
        assert_eq!(
            codes(&out[0]),
            vec![("a".to_string(), StatusCode::UnknownClass)]
        );
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn bounded_buffer_and_expiry() {
        let mut p = Pairer::new(2);
        p.push_camera_info(&info());
        assert!(p.push_detections_at(dets(1, &["a"]), ms(0)).is_empty());
        assert!(p.push_clouds_at(clouds(2, &["b"]), ms(100)).is_empty());
        let evicted = p.push_detections_at(dets(3, &["c"]), ms(200));
        assert_eq!(evicted.len(), 1);
        assert_eq!(
            codes(&evicted[0]),
            vec![("a".to_string(), StatusCode::Timeout)]
        );
        assert!(evicted[0].failures[0].reason.contains("buffer full"));
        let expired = p.expire(ms(150));
        assert_eq!(expired.len(), 1);
        assert_eq!(
            codes(&expired[0]),
            vec![("b".to_string(), StatusCode::Timeout)]
        );
        assert_eq!(p.pending(), 1);
        assert_eq!(
            codes(&p.finish()[0]),
            vec![("c".to_string(), StatusCode::NoCloud)]
        );
        assert_eq!(p.pending(), 0);
    }

    /// Issue 14, item 6: the array that supersedes another waits its own pairing time.
    #[test]
    fn a_superseding_half_times_out_by_its_own_arrival() {
        let mut p = Pairer::new(8);
        p.push_camera_info(&info());
        assert!(p.push_detections_at(dets(1, &["first"]), ms(0)).is_empty());
        let out = p.push_detections_at(dets(1, &["second"]), ms(400));
        assert_eq!(codes(&out[0]), vec![("first".to_string(), StatusCode::Timeout)]);
        assert!(out[0].failures[0].reason.contains("superseded"));
        assert_eq!(p.waiting_since(&Time { sec: 1, nanosec: 0 }), Some(ms(400)));
        // A 500 ms pairing wait, checked at 600 ms: the second array has waited 200 ms.
        assert!(p.expire(ms(600 - 500)).is_empty());
        let expired = p.expire(ms(950 - 500));
        assert_eq!(expired.len(), 1);
        assert_eq!(codes(&expired[0]), vec![("second".to_string(), StatusCode::Timeout)]);
        assert!(expired[0].failures[0].reason.contains("did not arrive"));
        assert_eq!(p.pending(), 0);
        // The same for clouds.
        assert!(p.push_clouds_at(clouds(2, &["c1"]), ms(1000)).is_empty());
        assert_eq!(p.push_clouds_at(clouds(2, &["c2"]), ms(1300)).len(), 1);
        assert!(p.expire(ms(1600 - 500)).is_empty());
        assert_eq!(codes(&p.expire(ms(1900 - 500))[0]), vec![("c2".to_string(), StatusCode::Timeout)]);
    }

    /// Issue 14, item 7: a stray stamp far in the future (or at the largest nanosec)
    /// expires only itself, and never evicts a good frame before older arrivals.
    #[test]
    fn a_stray_stamp_cannot_expire_or_evict_good_frames() {
        for stray in [Time { sec: 2_000_000_000, nanosec: 0 }, Time { sec: 5, nanosec: u32::MAX }] {
            let mut p = Pairer::new(8);
            p.push_camera_info(&info());
            let mut lone = dets(0, &["stray"]);
            lone.header.stamp = stray;
            assert!(p.push_detections_at(lone, ms(0)).is_empty());
            assert!(p.push_clouds_at(clouds(5, &["good"]), ms(400)).is_empty());
            let expired = p.expire(ms(550 - 500));
            assert_eq!(expired.len(), 1);
            assert_eq!(codes(&expired[0]), vec![("stray".to_string(), StatusCode::Timeout)]);
            let out = p.push_detections_at(dets(5, &["good"]), ms(650));
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].detections.len(), 1, "{:?}", out[0].failures);
            assert!(out[0].failures.is_empty());
        }
        // A full buffer evicts the longest-waiting entry, not the smallest stamp.
        let mut p = Pairer::new(2);
        let mut lone = dets(0, &["stray"]);
        lone.header.stamp = Time { sec: 2_000_000_000, nanosec: 0 };
        p.push_detections_at(lone, ms(0));
        p.push_detections_at(dets(1, &["a"]), ms(10));
        let evicted = p.push_detections_at(dets(2, &["b"]), ms(20));
        assert_eq!(codes(&evicted[0]), vec![("stray".to_string(), StatusCode::Timeout)]);
    }
}
