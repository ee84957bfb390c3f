//! Live pairing of camera_info, object clouds and detections into frames, and the
//! conversion of a frame's results into the output messages.
//!
//! Frames pair by exact header stamp; detections pair with clouds by id. The buffer
//! of partial frames is bounded (count and age): what is left over when a frame
//! times out, or is evicted, turns into statuses with a reason, never into silence.

use crate::geometry::{Camera, Category, PoseEstimate};
use crate::msgs::builtin_interfaces::Duration as RosDuration;
use crate::msgs::geometry_msgs::{Pose, Vector3};
use crate::msgs::georef_msgs::{ObjectCloudArray, RefinementStatus};
use crate::msgs::pointcloud::decode_xyz;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::{ColorRGBA, Header};
use crate::msgs::vision_msgs::{Detection3D, Detection3DArray};
use crate::msgs::visualization_msgs::{Marker, MarkerArray};
use crate::refine::{Detection, RefineError, Refinement};
use crate::status::StatusCode;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Bounds of the pairing buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PairingLimits {
    /// How long a partial frame waits for its other messages.
    pub timeout: Duration,
    /// Most partial frames kept; beyond it the oldest is given up (as a timeout).
    pub max_pending: usize,
}

impl Default for PairingLimits {
    fn default() -> Self {
        PairingLimits { timeout: Duration::from_millis(500), max_pending: 64 }
    }
}

/// One detection of a frame: ready for the refiner, or already failed.
#[derive(Debug, Clone)]
enum Slot {
    /// Index into [`Frame::detections`].
    Ready(usize),
    /// Failed before refinement (no cloud, undecodable cloud, no hypothesis).
    Failed(RefineError),
}

/// A complete frame: everything the worker needs, plus what the outputs copy.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The detections' header (copied to every output).
    pub header: Header,
    /// The camera of the frame's camera_info.
    pub camera: Camera,
    /// The refinable detections, in input order.
    pub detections: Vec<Detection>,
    /// The input messages, to echo ids, scores and classes.
    input: Vec<Detection3D>,
    /// Per input detection, then per orphan cloud.
    slots: Vec<Slot>,
    /// Clouds without a detection.
    orphans: Vec<RefineError>,
}

/// What a timed-out or evicted partial frame leaves behind.
#[derive(Debug, Clone)]
pub struct Expired {
    /// The stamp of the frame.
    pub header: Header,
    /// One status per detection (or per cloud, when the detections never came).
    pub statuses: Vec<RefinementStatus>,
}

#[derive(Default)]
struct Partial {
    first_arrival: Option<Instant>,
    info: Option<CameraInfo>,
    clouds: Option<ObjectCloudArray>,
    detections: Option<Detection3DArray>,
}

/// The pairing buffer, keyed by stamp.
pub struct FramePairer {
    limits: PairingLimits,
    pending: BTreeMap<u64, Partial>,
}

fn stamp_key(h: &Header) -> u64 {
    h.stamp.as_nanos()
}

fn status(header: &Header, id: &str, class_id: &str, code: StatusCode, reason: &str) -> RefinementStatus {
    RefinementStatus {
        header: header.clone(),
        id: id.to_string(),
        class_id: class_id.to_string(),
        code: code as u8,
        reason: reason.to_string(),
        ..RefinementStatus::default()
    }
}

fn class_of(d: &Detection3D) -> String {
    d.results.first().map(|r| r.hypothesis.class_id.clone()).unwrap_or_default()
}

impl FramePairer {
    /// An empty buffer.
    pub fn new(limits: PairingLimits) -> FramePairer {
        FramePairer { limits, pending: BTreeMap::new() }
    }

    /// Changes the bounds (applied at the next push or expiry).
    pub fn set_limits(&mut self, limits: PairingLimits) {
        self.limits = limits;
    }

    /// Partial frames waiting now.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    fn push(&mut self, key: u64, now: Instant, put: impl FnOnce(&mut Partial)) -> (Vec<(Frame, Instant)>, Vec<Expired>) {
        let entry = self.pending.entry(key).or_default();
        entry.first_arrival.get_or_insert(now);
        put(entry);
        let mut done = Vec::new();
        if entry.info.is_some() && entry.clouds.is_some() && entry.detections.is_some() {
            if let Some(p) = self.pending.remove(&key) {
                let first = p.first_arrival.unwrap_or(now);
                if let (Some(i), Some(c), Some(d)) = (p.info, p.clouds, p.detections) {
                    done.push((build_frame(&i, c, d), first));
                }
            }
        }
        let mut evicted = Vec::new();
        while self.pending.len() > self.limits.max_pending.max(1) {
            // Give up the frame that has waited longest.
            let oldest = self.pending.iter().min_by_key(|(_, p)| p.first_arrival).map(|(k, _)| *k);
            if let Some(p) = oldest.and_then(|k| self.pending.remove(&k)) {
                evicted.push(expired(p, "evicted: too many incomplete frames waiting"));
            }
        }
        (done, evicted)
    }

    /// Adds a camera_info; returns completed frames and any frames given up for room.
    pub fn push_camera_info(&mut self, m: CameraInfo, now: Instant) -> (Vec<(Frame, Instant)>, Vec<Expired>) {
        self.push(stamp_key(&m.header), now, |p| p.info = Some(m))
    }

    /// Adds a frame's object clouds.
    pub fn push_clouds(&mut self, m: ObjectCloudArray, now: Instant) -> (Vec<(Frame, Instant)>, Vec<Expired>) {
        self.push(stamp_key(&m.header), now, |p| p.clouds = Some(m))
    }

    /// Adds a frame's detections.
    pub fn push_detections(&mut self, m: Detection3DArray, now: Instant) -> (Vec<(Frame, Instant)>, Vec<Expired>) {
        self.push(stamp_key(&m.header), now, |p| p.detections = Some(m))
    }

    /// Gives up the partial frames older than the timeout.
    pub fn expire(&mut self, now: Instant) -> Vec<Expired> {
        let timeout = self.limits.timeout;
        let old: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| p.first_arrival.is_some_and(|t| now.duration_since(t) >= timeout))
            .map(|(k, _)| *k)
            .collect();
        old.into_iter()
            .filter_map(|k| self.pending.remove(&k))
            .map(|p| expired(p, &format!("timed out after {} ms", timeout.as_millis())))
            .collect()
    }
}

/// The statuses of a partial frame: what is missing decides the code.
fn expired(p: Partial, why: &str) -> Expired {
    let header = p
        .detections
        .as_ref()
        .map(|d| d.header.clone())
        .or_else(|| p.clouds.as_ref().map(|c| c.header.clone()))
        .or_else(|| p.info.as_ref().map(|i| i.header.clone()))
        .unwrap_or_default();
    let mut statuses = Vec::new();
    if let Some(dets) = &p.detections {
        for d in &dets.detections {
            let has_cloud = p.clouds.as_ref().is_some_and(|c| c.clouds.iter().any(|o| o.id == d.id));
            let (code, reason) = if p.clouds.is_none() {
                (StatusCode::NoCloud, format!("{why}: the frame's object clouds never arrived"))
            } else if !has_cloud {
                (StatusCode::NoCloud, format!("{why}: no object cloud with id {:?}", d.id))
            } else if p.info.is_none() {
                (StatusCode::NoCameraInfo, format!("{why}: the frame's camera_info never arrived"))
            } else {
                (StatusCode::Timeout, why.to_string())
            };
            statuses.push(status(&header, &d.id, &class_of(d), code, &reason));
        }
    } else if let Some(clouds) = &p.clouds {
        for c in &clouds.clouds {
            let reason = format!("{why}: the frame's detections never arrived");
            statuses.push(status(&header, &c.id, "", StatusCode::NoDetection, &reason));
        }
    }
    Expired { header, statuses }
}

/// Turns one detection message into the refiner's input, or the reason it cannot be.
fn to_detection(d: &Detection3D, clouds: &ObjectCloudArray) -> Result<Detection, RefineError> {
    let fail = |code, reason: String| RefineError { id: d.id.clone(), code, reason };
    let cloud = clouds
        .clouds
        .iter()
        .find(|c| c.id == d.id)
        .ok_or_else(|| fail(StatusCode::NoCloud, format!("no object cloud with id {:?} in the frame", d.id)))?;
    let points = decode_xyz(&cloud.cloud).map_err(|e| fail(StatusCode::MalformedCloud, e.to_string()))?;
    let hyp = d
        .results
        .first()
        .ok_or_else(|| fail(StatusCode::BadPose, "the detection has no hypothesis (results is empty)".into()))?;
    let (rotation, translation) = hyp
        .pose
        .pose
        .to_rotation_translation()
        .ok_or_else(|| fail(StatusCode::BadPose, "the initial pose is not finite or its quaternion is zero".into()))?;
    let s = &d.bbox.size;
    Ok(Detection {
        id: d.id.clone(),
        class: hyp.hypothesis.class_id.clone(),
        initial: PoseEstimate { rotation, translation, size: nalgebra::Vector3::new(s.x, s.y, s.z) },
        points,
    })
}

fn build_frame(info: &CameraInfo, clouds: ObjectCloudArray, dets: Detection3DArray) -> Frame {
    let header = dets.header.clone();
    let camera = info.camera();
    let mut detections = Vec::new();
    let mut slots = Vec::with_capacity(dets.detections.len());
    for d in &dets.detections {
        let slot = match &camera {
            Err(reason) => Slot::Failed(RefineError { id: d.id.clone(), code: StatusCode::NoCameraInfo, reason: reason.clone() }),
            Ok(_) => match to_detection(d, &clouds) {
                Ok(det) => {
                    detections.push(det);
                    Slot::Ready(detections.len() - 1)
                }
                Err(e) => Slot::Failed(e),
            },
        };
        slots.push(slot);
    }
    let orphans = clouds
        .clouds
        .iter()
        .filter(|c| !dets.detections.iter().any(|d| d.id == c.id))
        .map(|c| RefineError {
            id: c.id.clone(),
            code: StatusCode::NoDetection,
            reason: format!("object cloud {:?} has no detection in the frame", c.id),
        })
        .collect();
    Frame { header, camera: camera.unwrap_or(Camera::REAL275), detections, input: dets.detections, slots, orphans }
}

/// A frame's three outputs.
#[derive(Debug, Clone)]
pub struct FrameOutputs {
    /// The refined detections (only those refined), with the input's header and ids.
    pub refined: Detection3DArray,
    /// One status per input detection, then one per orphan cloud.
    pub statuses: Vec<RefinementStatus>,
    /// A box per refined detection, after a DELETEALL of the previous frame's boxes.
    pub markers: MarkerArray,
}

/// Statuses for a frame dropped before refinement.
pub fn dropped_statuses(frame: &Frame, reason: &str) -> Vec<RefinementStatus> {
    frame.input.iter().map(|d| status(&frame.header, &d.id, &class_of(d), StatusCode::Dropped, reason)).collect()
}

fn rotation_angle_deg(a: &nalgebra::Matrix3<f64>, b: &nalgebra::Matrix3<f64>) -> f64 {
    let c = (((a.transpose() * b).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

fn color(category: Category) -> ColorRGBA {
    let (r, g, b) = match category {
        Category::Bottle => (0.12, 0.47, 0.71),
        Category::Bowl => (1.0, 0.5, 0.05),
        Category::Camera => (0.17, 0.63, 0.17),
        Category::Can => (0.84, 0.15, 0.16),
        Category::Laptop => (0.58, 0.4, 0.74),
        Category::Mug => (0.55, 0.34, 0.29),
    };
    ColorRGBA { r, g, b, a: 0.6 }
}

/// Builds the outputs of a frame from the refiner's results (one per `frame.detections`).
pub fn outputs(frame: &Frame, results: &[Result<Refinement, RefineError>], elapsed: Duration) -> FrameOutputs {
    let elapsed = RosDuration { sec: elapsed.as_secs() as i32, nanosec: elapsed.subsec_nanos() };
    let mut refined = Detection3DArray { header: frame.header.clone(), detections: Vec::new() };
    let mut statuses = Vec::with_capacity(frame.slots.len() + frame.orphans.len());
    let mut markers = vec![Marker { header: frame.header.clone(), ns: "georef".into(), action: Marker::DELETEALL, ..Marker::default() }];
    for (input, slot) in frame.input.iter().zip(&frame.slots) {
        let class_id = class_of(input);
        let outcome = match slot {
            Slot::Failed(e) => Err(e.clone()),
            Slot::Ready(i) => results.get(*i).cloned().unwrap_or_else(|| {
                Err(RefineError { id: input.id.clone(), code: StatusCode::Internal, reason: "the refiner returned no result".into() })
            }),
        };
        match outcome {
            Err(e) => {
                let mut s = status(&frame.header, &input.id, &class_id, e.code, &e.reason);
                s.elapsed = elapsed.clone();
                statuses.push(s);
            }
            Ok(r) => {
                let Some(last) = r.trajectory.last() else {
                    statuses.push(status(&frame.header, &input.id, &class_id, StatusCode::Internal, "empty trajectory"));
                    continue;
                };
                let pose = Pose::from_rotation_translation(&last.rotation, &last.translation);
                let mut out = input.clone();
                out.header = frame.header.clone();
                if let Some(h) = out.results.first_mut() {
                    h.pose.pose = pose.clone();
                }
                out.bbox.center = pose.clone();
                out.bbox.size = Vector3 { x: last.size.x, y: last.size.y, z: last.size.z };
                let steps = r.trajectory.windows(2);
                let rotation_change_deg = steps.clone().map(|w| rotation_angle_deg(&w[0].rotation, &w[1].rotation)).collect();
                let translation_change_m = steps.map(|w| (w[1].translation - w[0].translation).norm()).collect();
                statuses.push(RefinementStatus {
                    header: frame.header.clone(),
                    id: input.id.clone(),
                    class_id: class_id.clone(),
                    code: StatusCode::Ok as u8,
                    reason: String::new(),
                    iterations: r.trajectory.len().saturating_sub(1) as u32,
                    rotation_change_deg,
                    translation_change_m,
                    elapsed: elapsed.clone(),
                });
                markers.push(Marker {
                    header: frame.header.clone(),
                    ns: "georef".into(),
                    id: markers.len() as i32,
                    type_: Marker::CUBE,
                    action: Marker::ADD,
                    pose,
                    scale: out.bbox.size.clone(),
                    color: color(r.category),
                    text: input.id.clone(),
                    ..Marker::default()
                });
                refined.detections.push(out);
            }
        }
    }
    for o in &frame.orphans {
        let mut s = status(&frame.header, &o.id, "", o.code, &o.reason);
        s.elapsed = elapsed.clone();
        statuses.push(s);
    }
    FrameOutputs { refined, statuses, markers: MarkerArray { markers } }
}
