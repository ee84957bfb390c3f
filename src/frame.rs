//! Pairing camera_info, object clouds and detections into frames, and turning a
//! frame's refinement results into the output messages. Shared by `georef replay`
//! (messages from a bag) and the node (messages from DDS): nothing here knows where the
//! messages came from or what time it is; the caller drives [`Pairer::expire`].
//!
//! The layout (see `docs/bag-layout.md`):
//! - `/camera/camera_info` (sensor_msgs/CameraInfo): the latest one serves every frame;
//! - `/georef/object_clouds` (georef_msgs/ObjectCloudArray) and `/georef/detections`
//!   (vision_msgs/Detection3DArray) pair by exact header stamp; inside a frame each
//!   detection pairs with the cloud of the same id;
//! - a detection's initial pose is `results[0].pose.pose`, its size `bbox.size`, its
//!   class `results[0].hypothesis.class_id`, its score `results[0].hypothesis.score`;
//! - `/georef/ground_truth` (Detection3DArray) has the same fields with score 1 and, for
//!   mugs, `results[1].hypothesis = {class_id: "handle_visible", score: 1 or 0}`.

use crate::geometry::{Camera, PoseEstimate};
use crate::msgs::builtin_interfaces::{Duration, Time};
use crate::msgs::geometry_msgs::{Point, Pose, PoseWithCovariance, Vector3};
use crate::msgs::georef_msgs::{ObjectCloudArray, RefinementStatus};
use crate::msgs::pointcloud::decode_xyz;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::{ColorRGBA, Header};
use crate::msgs::vision_msgs::{
    BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose,
};
use crate::msgs::visualization_msgs::{Marker, MarkerArray};
use crate::refine::{Detection, RefineError, Refinement};
use crate::status::StatusCode;
use std::collections::{BTreeMap, HashMap, HashSet};

/// Camera intrinsics (input).
pub const TOPIC_CAMERA_INFO: &str = "/camera/camera_info";
/// Segmented object clouds (input).
pub const TOPIC_OBJECT_CLOUDS: &str = "/georef/object_clouds";
/// Initial detections (input).
pub const TOPIC_DETECTIONS: &str = "/georef/detections";
/// Ground truth for the metrics (optional input).
pub const TOPIC_GROUND_TRUTH: &str = "/georef/ground_truth";
/// Refined detections (output).
pub const TOPIC_REFINED: &str = "/georef/refined";
/// One RefinementStatus per detection (output).
pub const TOPIC_STATUS: &str = "/georef/status";
/// Wireframes of the refined boxes (output).
pub const TOPIC_MARKERS: &str = "/georef/markers";

/// The `class_id` of the ground truth's second hypothesis telling whether a mug's handle
/// is visible (score 1) or not (score 0).
pub const HANDLE_VISIBLE: &str = "handle_visible";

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

/// The fields georef reads from a Detection3D.
#[derive(Debug, Clone, PartialEq)]
pub struct ParsedDetection {
    /// `id`.
    pub id: String,
    /// `results[0].hypothesis.class_id`.
    pub class: String,
    /// `results[0].hypothesis.score`.
    pub score: f64,
    /// `results[0].pose.pose` with size `bbox.size`.
    pub estimate: PoseEstimate,
}

/// Reads a detection's id, class, score, pose and size. Only what cannot be
/// represented fails here (no hypothesis, a pose that names no rotation); the class
/// and size are judged by the refiner.
pub fn parse_detection(d: &Detection3D) -> Result<ParsedDetection, Failure> {
    let Some(first) = d.results.first() else {
        return Err(Failure {
            id: d.id.clone(),
            class: String::new(),
            code: StatusCode::UnknownClass,
            reason: "Detection3D has no results: no class, score or initial pose".into(),
        });
    };
    let class = first.hypothesis.class_id.clone();
    let Some((rotation, translation)) = first.pose.pose.to_rotation_translation() else {
        return Err(Failure {
            id: d.id.clone(),
            class,
            code: StatusCode::BadPose,
            reason: format!(
                "results[0].pose.pose is not a usable pose (orientation {:?}, position {:?})",
                first.pose.pose.orientation, first.pose.pose.position
            ),
        });
    };
    Ok(ParsedDetection {
        id: d.id.clone(),
        class,
        score: first.hypothesis.score,
        estimate: PoseEstimate {
            rotation,
            translation,
            size: d.bbox.size.into(),
        },
    })
}

/// Builds a Detection3D in the layout's convention (pose in `results[0]` and in the box
/// centre, size in the box) — for detectors, the REAL275 converter and our outputs.
pub fn detection_message(
    header: &Header,
    id: &str,
    class: &str,
    estimate: &PoseEstimate,
    score: f64,
) -> Detection3D {
    let pose = Pose::from_rotation_translation(&estimate.rotation, &estimate.translation);
    Detection3D {
        header: header.clone(),
        results: vec![ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis {
                class_id: class.to_string(),
                score,
            },
            pose: PoseWithCovariance {
                pose,
                covariance: [0.0; 36],
            },
        }],
        bbox: BoundingBox3D {
            center: pose,
            size: estimate.size.into(),
        },
        id: id.to_string(),
    }
}

/// One ground-truth object.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruthObject {
    /// Its id (free-form; the converter uses `scene_N/XXXX/gt_k`).
    pub id: String,
    /// The category name.
    pub class: String,
    /// The true pose and size.
    pub estimate: PoseEstimate,
    /// For mugs: whether the handle is visible (decides the symmetry in the metrics);
    /// `None` when the message does not say.
    pub handle_visible: Option<bool>,
}

/// Builds a `/georef/ground_truth` entry: score 1, and the handle hypothesis when given.
pub fn ground_truth_message(header: &Header, object: &GroundTruthObject) -> Detection3D {
    let mut d = detection_message(header, &object.id, &object.class, &object.estimate, 1.0);
    if let Some(visible) = object.handle_visible {
        let mut second = d.results[0].clone();
        second.hypothesis = ObjectHypothesis {
            class_id: HANDLE_VISIBLE.into(),
            score: if visible { 1.0 } else { 0.0 },
        };
        d.results.push(second);
    }
    d
}

/// Reads a ground-truth array; entries that cannot be read come back as failures.
pub fn parse_ground_truth(msg: &Detection3DArray) -> (Vec<GroundTruthObject>, Vec<Failure>) {
    let mut objects = Vec::new();
    let mut failures = Vec::new();
    for d in &msg.detections {
        match parse_detection(d) {
            Ok(p) => {
                let handle_visible = d
                    .results
                    .iter()
                    .skip(1)
                    .find(|r| r.hypothesis.class_id == HANDLE_VISIBLE)
                    .map(|r| r.hypothesis.score >= 0.5);
                objects.push(GroundTruthObject {
                    id: p.id,
                    class: p.class,
                    estimate: p.estimate,
                    handle_visible,
                });
            }
            Err(f) => failures.push(f),
        }
    }
    (objects, failures)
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
    }
}

fn fmt_stamp(t: &Time) -> String {
    format!("{}.{:09}", t.sec, t.nanosec)
}

/// The messages one frame produces.
#[derive(Debug, Clone)]
pub struct FrameOutput {
    /// `/georef/refined`: the refined detections (only those refined), input header and ids.
    pub refined: Detection3DArray,
    /// `/georef/status`: one per detection and orphan cloud, failures included.
    pub statuses: Vec<RefinementStatus>,
    /// `/georef/markers`: a DELETEALL, then one wireframe box per refined detection.
    pub markers: MarkerArray,
}

/// Rotation angle (degrees) and translation distance (metres) from `a` to `b`.
pub fn pose_change(a: &PoseEstimate, b: &PoseEstimate) -> (f64, f64) {
    let r = a.rotation.transpose() * b.rotation;
    let cos = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    (
        cos.acos().to_degrees(),
        (b.translation - a.translation).norm(),
    )
}

/// Builds a frame's output messages from the refiner's results (one per
/// `frame.detections` entry, in order) and the frame's own failures.
pub fn frame_outputs(
    frame: &Frame,
    results: &[Result<Refinement, RefineError>],
    elapsed: std::time::Duration,
) -> FrameOutput {
    let elapsed = Duration::from(elapsed);
    let header = &frame.header;
    let mut refined = Detection3DArray {
        header: header.clone(),
        detections: vec![],
    };
    let mut statuses = Vec::new();
    let mut markers = MarkerArray {
        markers: vec![Marker {
            header: header.clone(),
            ns: "georef_refined".into(),
            action: Marker::DELETEALL,
            ..Default::default()
        }],
    };
    let status = |id: &str, class: &str, code: StatusCode, reason: &str| RefinementStatus {
        header: header.clone(),
        id: id.to_string(),
        class_id: class.to_string(),
        code: code as u8,
        reason: reason.to_string(),
        iterations: 0,
        rotation_change_deg: vec![],
        translation_change_m: vec![],
        elapsed,
    };
    for (i, det) in frame.detections.iter().enumerate() {
        let score = frame.scores.get(i).copied().unwrap_or(0.0);
        match results.get(i) {
            Some(Ok(r)) => {
                let Some(last) = r.trajectory.last() else {
                    statuses.push(status(
                        &det.id,
                        &det.class,
                        StatusCode::Internal,
                        "refiner returned an empty trajectory",
                    ));
                    continue;
                };
                let (rot, trans): (Vec<f64>, Vec<f64>) = r
                    .trajectory
                    .windows(2)
                    .map(|w| pose_change(&w[0], &w[1]))
                    .unzip();
                let mut s = status(&det.id, &det.class, StatusCode::Ok, "");
                s.iterations = rot.len() as u32;
                s.rotation_change_deg = rot;
                s.translation_change_m = trans;
                statuses.push(s);
                refined.detections.push(detection_message(
                    header,
                    &det.id,
                    r.category.name(),
                    last,
                    score,
                ));
                markers
                    .markers
                    .push(box_marker(header, markers.markers.len() as i32, last));
            }
            Some(Err(e)) => statuses.push(status(&det.id, &det.class, e.code, &e.reason)),
            None => statuses.push(status(
                &det.id,
                &det.class,
                StatusCode::Internal,
                "refiner returned fewer results than detections",
            )),
        }
    }
    for f in &frame.failures {
        statuses.push(status(&f.id, &f.class, f.code, &f.reason));
    }
    FrameOutput {
        refined,
        statuses,
        markers,
    }
}

/// The 12 edges of a posed box as a LINE_LIST in the camera frame.
fn box_marker(header: &Header, id: i32, estimate: &PoseEstimate) -> Marker {
    let c = estimate.box_corners();
    // Corner index bits are the x, y, z signs: edges join corners one bit apart.
    let mut points = Vec::with_capacity(24);
    for a in 0..8usize {
        for bit in [1usize, 2, 4] {
            if a & bit == 0 {
                for p in [c[a], c[a | bit]] {
                    points.push(Point {
                        x: p.x,
                        y: p.y,
                        z: p.z,
                    });
                }
            }
        }
    }
    Marker {
        header: header.clone(),
        ns: "georef_refined".into(),
        id,
        type_: Marker::LINE_LIST,
        action: Marker::ADD,
        pose: Pose::default(),
        scale: Vector3 {
            x: 0.003,
            y: 0.0,
            z: 0.0,
        },
        color: ColorRGBA {
            r: 0.1,
            g: 0.9,
            b: 0.2,
            a: 1.0,
        },
        points,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::georef_msgs::ObjectCloud;
    use crate::msgs::pointcloud::encode_xyz;
    use nalgebra::{Matrix3, Point3, Vector3 as V3};

    fn hdr(sec: i32) -> Header {
        Header {
            stamp: Time { sec, nanosec: 0 },
            frame_id: "cam".into(),
        }
    }

    fn est() -> PoseEstimate {
        PoseEstimate {
            rotation: Matrix3::identity(),
            translation: V3::new(0.0, 0.0, 1.0),
            size: V3::new(0.1, 0.2, 0.1),
        }
    }

    fn dets(sec: i32, ids: &[&str]) -> Detection3DArray {
        Detection3DArray {
            header: hdr(sec),
            detections: ids
                .iter()
                .map(|id| detection_message(&hdr(sec), id, "mug", &est(), 0.8))
                .collect(),
        }
    }

    fn clouds(sec: i32, ids: &[&str]) -> ObjectCloudArray {
        let pts = vec![Point3::new(0.0f32, 0.0, 1.0); 3];
        ObjectCloudArray {
            header: hdr(sec),
            clouds: ids
                .iter()
                .map(|id| ObjectCloud {
                    id: id.to_string(),
                    cloud: encode_xyz(hdr(sec), &pts),
                })
                .collect(),
        }
    }

    fn info() -> CameraInfo {
        CameraInfo::from_camera(hdr(0), &Camera::REAL275)
    }

    fn codes(f: &Frame) -> Vec<(String, StatusCode)> {
        f.failures.iter().map(|x| (x.id.clone(), x.code)).collect()
    }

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

    #[test]
    fn outputs_carry_ids_changes_and_failures() {
        let mut p = Pairer::new(4);
        p.push_camera_info(&info());
        p.push_clouds(clouds(5, &["a", "b", "orphan"]));
        let frame = p.push_detections(dets(5, &["a", "b"])).pop().unwrap();
        let mut moved = est();
        moved.translation.x += 0.03;
        moved.rotation =
            nalgebra::Rotation3::from_axis_angle(&V3::y_axis(), 10f64.to_radians()).into_inner();
        let results = vec![
            Ok(Refinement {
                id: "a".into(),
                category: crate::geometry::Category::Mug,
                trajectory: vec![est(), moved, moved],
                fit: vec![crate::refine::Fit::NONE; 3],
                points_in: 3,
                points_dropped: 0,
            }),
            Err(RefineError {
                id: "b".into(),
                code: StatusCode::UnknownClass,
                reason: "no prior".into(),
            }),
        ];
        let out = frame_outputs(&frame, &results, std::time::Duration::from_millis(1500));
        assert_eq!(out.refined.header, frame.header);
        assert_eq!(out.refined.detections.len(), 1);
        let parsed = parse_detection(&out.refined.detections[0]).unwrap();
        assert_eq!(
            (parsed.id.as_str(), parsed.class.as_str(), parsed.score),
            ("a", "mug", 0.8)
        );
        assert!((parsed.estimate.rotation - moved.rotation).abs().max() < 1e-9);
        let s: Vec<(&str, u8)> = out
            .statuses
            .iter()
            .map(|s| (s.id.as_str(), s.code))
            .collect();
        assert_eq!(
            s,
            vec![
                ("a", 0),
                ("b", StatusCode::UnknownClass as u8),
                ("orphan", StatusCode::NoDetection as u8)
            ]
        );
        assert_eq!(out.statuses[0].iterations, 2);
        assert!((out.statuses[0].rotation_change_deg[0] - 10.0).abs() < 1e-9);
        assert!((out.statuses[0].translation_change_m[0] - 0.03).abs() < 1e-12);
        assert_eq!(out.statuses[0].rotation_change_deg[1], 0.0);
        assert_eq!(out.statuses[1].reason, "no prior");
        assert_eq!(
            out.statuses[0].elapsed,
            Duration {
                sec: 1,
                nanosec: 500_000_000
            }
        );
        assert_eq!(out.markers.markers.len(), 2);
        assert_eq!(out.markers.markers[0].action, Marker::DELETEALL);
        assert_eq!(out.markers.markers[1].points.len(), 24);
        let dropped = frame.into_failed(StatusCode::Dropped, "overload");
        let out = frame_outputs(&dropped, &[], std::time::Duration::ZERO);
        let s: Vec<(&str, u8)> = out
            .statuses
            .iter()
            .map(|s| (s.id.as_str(), s.code))
            .collect();
        assert_eq!(
            s,
            vec![
                ("a", 9),
                ("b", 9),
                ("orphan", StatusCode::NoDetection as u8)
            ]
        );
        assert!(out.refined.detections.is_empty());
    }

    #[test]
    fn ground_truth_round_trips_with_handle() {
        let objs = [
            GroundTruthObject {
                id: "g0".into(),
                class: "mug".into(),
                estimate: est(),
                handle_visible: Some(false),
            },
            GroundTruthObject {
                id: "g1".into(),
                class: "bowl".into(),
                estimate: est(),
                handle_visible: None,
            },
        ];
        let msg = Detection3DArray {
            header: hdr(1),
            detections: objs
                .iter()
                .map(|o| ground_truth_message(&hdr(1), o))
                .collect(),
        };
        assert_eq!(
            msg.detections[0].results[1].hypothesis.class_id,
            HANDLE_VISIBLE
        );
        assert_eq!(msg.detections[0].results[0].hypothesis.score, 1.0);
        let (back, failures) = parse_ground_truth(&msg);
        assert!(failures.is_empty());
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].handle_visible, Some(false));
        assert_eq!(back[1].handle_visible, None);
        assert!((back[0].estimate.translation - est().translation).norm() < 1e-12);
    }
}
