//! Pairing camera_info, object clouds and detections into [`Frame`]s by header stamp.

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

#[derive(Debug, Default)]
struct Pending {
    detections: Option<Detection3DArray>,
    clouds: Option<ObjectCloudArray>,
}

/// Pairs the input streams into [`Frame`]s, with a bounded number of incomplete frames.
///
/// Feed messages in any order; a frame comes out as soon as both its detections and its
/// clouds are in. Incomplete frames leave through [`Pairer::expire`] (the node's pairing
/// timeout, status [`StatusCode::Timeout`]), through [`Pairer::finish`] (end of input,
/// [`StatusCode::NoCloud`] / [`StatusCode::NoDetection`]) or, when more than
/// `max_pending` are waiting, oldest first as timeouts — so memory stays bounded
/// whatever arrives.
#[derive(Debug)]
pub struct Pairer {
    max_pending: usize,
    camera: Option<Result<Camera, String>>,
    pending: BTreeMap<Time, Pending>,
}

impl Pairer {
    /// A pairer holding at most `max_pending` incomplete frames (at least 1).
    pub fn new(max_pending: usize) -> Self {
        Pairer {
            max_pending: max_pending.max(1),
            camera: None,
            pending: BTreeMap::new(),
        }
    }

    /// Records the latest camera_info (an unusable one makes later frames fail with
    /// [`StatusCode::NoCameraInfo`] and its reason).
    pub fn push_camera_info(&mut self, info: &CameraInfo) {
        self.camera = Some(info.camera());
    }

    /// Adds a frame's detections; returns the frames this completes or evicts.
    pub fn push_detections(&mut self, msg: Detection3DArray) -> Vec<Frame> {
        let stamp = msg.header.stamp;
        let entry = self.pending.entry(stamp).or_default();
        if entry.detections.is_some() {
            // A second array with the same stamp: the earlier one is superseded; its
            // detections are reported rather than silently lost.
            let old = entry.detections.replace(msg).expect("checked");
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

    /// Adds a frame's object clouds; returns the frames this completes or evicts.
    pub fn push_clouds(&mut self, msg: ObjectCloudArray) -> Vec<Frame> {
        let stamp = msg.header.stamp;
        let entry = self.pending.entry(stamp).or_default();
        if entry.clouds.is_some() {
            let old = entry.clouds.replace(msg).expect("checked");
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

    /// Incomplete frames waiting.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Gives up on incomplete frames stamped before `before`: their detections and
    /// clouds come back as [`StatusCode::Timeout`] failures.
    pub fn expire(&mut self, before: Time) -> Vec<Frame> {
        let keep = self.pending.split_off(&before);
        let old = std::mem::replace(&mut self.pending, keep);
        old.into_values()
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
    /// [`StatusCode::NoCloud`] and its clouds as [`StatusCode::NoDetection`].
    pub fn finish(&mut self) -> Vec<Frame> {
        let old = std::mem::take(&mut self.pending);
        old.into_values()
            .map(|p| self.incomplete(p, StatusCode::NoCloud, ""))
            .collect()
    }

    fn complete_or_evict(&mut self, stamp: Time) -> Vec<Frame> {
        let mut out = Vec::new();
        if let Some(p) = self.pending.get(&stamp) {
            if p.detections.is_some() && p.clouds.is_some() {
                let p = self.pending.remove(&stamp).expect("present");
                out.push(self.pair(p.detections.expect("checked"), p.clouds.expect("checked")));
            }
        }
        while self.pending.len() > self.max_pending {
            let (_, p) = self.pending.pop_first().expect("non-empty");
            let reason = format!(
                "pairing buffer full ({} incomplete frames)",
                self.max_pending
            );
            out.push(self.incomplete(p, StatusCode::Timeout, &reason));
        }
        out
    }

    /// A frame with only one half. `code` Timeout applies to both halves; otherwise the
    /// end-of-input codes (NoCloud for detections, NoDetection for clouds) apply.
    fn incomplete(&self, p: Pending, code: StatusCode, reason: &str) -> Frame {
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
            None => Some("no camera_info received before this frame".to_string()),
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
    fn bad_pose_and_missing_camera() {
        let mut p = Pairer::new(8);
        p.push_clouds(clouds(1, &["a", "b"]));
        let out = p.push_detections(dets(1, &["a"]));
        assert_eq!(
            codes(&out[0]),
            vec![
                ("a".to_string(), StatusCode::NoCameraInfo),
                ("b".to_string(), StatusCode::NoDetection)
            ]
        );
        let mut bad = info();
        bad.k[0] = 0.0;
        p.push_camera_info(&bad);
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

    #[test]
    fn bounded_buffer_and_expiry() {
        let mut p = Pairer::new(2);
        p.push_camera_info(&info());
        assert!(p.push_detections(dets(1, &["a"])).is_empty());
        assert!(p.push_clouds(clouds(2, &["b"])).is_empty());
        let evicted = p.push_detections(dets(3, &["c"]));
        assert_eq!(evicted.len(), 1);
        assert_eq!(
            codes(&evicted[0]),
            vec![("a".to_string(), StatusCode::Timeout)]
        );
        assert!(evicted[0].failures[0].reason.contains("buffer full"));
        let expired = p.expire(Time { sec: 3, nanosec: 0 });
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
}
