//! One REAL275 frame on disk → one plain [`Frame`]: camera, detections with their
//! clouds, and ground truth paired with the detections.

use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Point3, Vector3};

use super::depth::{self, DepthImage, ImageError, InstanceMask};
use super::init::{InitDetection, InitError};
use super::label::{self, LabelError, LabelInstance};
use super::meta::{self, MetaError};
use super::rle::RleError;
use crate::geometry::{Camera, Category, PoseEstimate};

/// A detection overlapping a ground-truth instance's mask by at least this IoU (and of
/// the same class) is that instance's detection; below it, a false positive.
pub const PAIRING_IOU: f64 = 0.5;

/// A frame of the test split: `scene_N/XXXX`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct FrameKey {
    /// The scene number N.
    pub scene: u32,
    /// The frame number within the scene.
    pub frame: u32,
}

/// Frames per second of the synthetic clock that turns frame numbers into stamps.
const STAMP_FPS: u32 = 10;
/// Seconds between the starts of consecutive scenes on that clock.
const SCENE_SECONDS: u32 = 1000;
/// The largest frame number a scene can hold without overlapping the next one.
pub const MAX_FRAME: u32 = SCENE_SECONDS * STAMP_FPS - 1;

impl FrameKey {
    /// Parses a list line such as `real_test/scene_1/0000` (or a bare `scene_1/0000`).
    pub fn parse(line: &str) -> Option<FrameKey> {
        let mut parts = line.trim().trim_end_matches('/').rsplit('/');
        let frame = parts.next()?;
        let scene = parts.next()?.strip_prefix("scene_")?;
        if frame.is_empty() || !frame.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        Some(FrameKey {
            scene: scene.parse().ok()?,
            frame: frame.parse().ok()?,
        })
    }

    /// The header stamp of the frame's messages, as (sec, nanosec): scene N starts at
    /// N·1000 s and its frames follow at 10 Hz, so stamps are unique, ordered like the
    /// dataset, and the same in every conversion. `None` past [`MAX_FRAME`].
    pub fn stamp(&self) -> Option<(i32, u32)> {
        if self.frame > MAX_FRAME {
            return None;
        }
        let sec = i64::from(self.scene) * i64::from(SCENE_SECONDS) + i64::from(self.frame / STAMP_FPS);
        let nanosec = (self.frame % STAMP_FPS) * (1_000_000_000 / STAMP_FPS);
        Some((i32::try_from(sec).ok()?, nanosec))
    }

    /// The id of the frame's k-th initial detection (and of its cloud).
    pub fn detection_id(&self, k: usize) -> String {
        format!("{self}/{k}")
    }
}

impl fmt::Display for FrameKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "scene_{}/{:04}", self.scene, self.frame)
    }
}

/// Why a frame could not be converted; the conversion skips it and goes on.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// A file of the frame could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: std::io::Error,
    },
    /// The depth or mask PNG is unusable.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The meta file is malformed.
    #[error("{path}: {source}")]
    Meta {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: MetaError,
    },
    /// The label pickle is unusable.
    #[error("{path}: {source}")]
    Label {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: LabelError,
    },
    /// The label and the meta file disagree about an instance.
    #[error("{path}: instance {instance_id} has class {label_class} in the label but {meta_class} in the meta file")]
    ClassDisagrees {
        /// The label file.
        path: PathBuf,
        /// The instance.
        instance_id: i64,
        /// Its class in the label.
        label_class: i64,
        /// Its class in the meta file.
        meta_class: u32,
    },
    /// The depth and mask images differ in size.
    #[error("mask is {mask_w}x{mask_h} but depth is {depth_w}x{depth_h}")]
    MaskSize {
        /// Mask width.
        mask_w: u32,
        /// Mask height.
        mask_h: u32,
        /// Depth width.
        depth_w: u32,
        /// Depth height.
        depth_h: u32,
    },
    /// The initial-pose file has no or a malformed entry for the frame.
    #[error(transparent)]
    Init(#[from] InitError),
    /// The initial-pose file has no entry for the frame.
    #[error("the initial-pose file has no entry for this frame")]
    NoInitEntry,
    /// A detection's mask cannot be decoded or does not fit the image.
    #[error("initial detection {index}: segmentation: {source}")]
    Rle {
        /// The detection's index in the frame's list.
        index: usize,
        /// The reason.
        source: RleError,
    },
    /// The frame number does not fit the stamp clock.
    #[error("scene or frame number outside the stamp clock (frames 0..={MAX_FRAME})")]
    FrameNumber,
}

/// An initial detection with its segmented cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// `scene_N/XXXX/k`, shared with its cloud.
    pub id: String,
    /// The NOCS class id (1..6; anything else is passed on for replay to reject).
    pub class_id: i64,
    /// The initial pose and metric size.
    pub pose: PoseEstimate,
    /// The detector's score.
    pub score: f64,
    /// The mask's pixels with depth, back-projected (metres, camera frame).
    pub points: Vec<Point3<f32>>,
    /// Index into [`Frame::ground_truth`] of the instance this detection found, or
    /// `None` for a false positive.
    pub ground_truth: Option<usize>,
    /// The mask IoU with that instance (0 for a false positive).
    pub overlap: f64,
}

impl Detection {
    /// The category, when the class id is one of the six.
    pub fn category(&self) -> Option<Category> {
        category_of(self.class_id)
    }

    /// Whether the initial `R` is a rotation (orthonormal to 1e-3, determinant +1).
    /// The bag stores orientations as quaternions, which turn any matrix into some
    /// rotation, so the converter reports those that were not.
    pub fn has_rotation(&self) -> bool {
        let r = &self.pose.rotation;
        let off = (r.transpose() * r - Matrix3::identity()).abs().max();
        off <= 1e-3 && (r.determinant() - 1.0).abs() <= 1e-3
    }
}

/// A ground-truth instance of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// The instance's id in the mask.
    pub instance_id: i64,
    /// The NOCS class id.
    pub class_id: i64,
    /// The model name.
    pub model: String,
    /// Pose and metric size.
    pub pose: PoseEstimate,
    /// Mug handle visibility (true for other classes in the release's files).
    pub handle_visible: bool,
}

impl GroundTruth {
    /// The category, when the class id is one of the six.
    pub fn category(&self) -> Option<Category> {
        category_of(self.class_id)
    }
}

/// A converted frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Which frame.
    pub key: FrameKey,
    /// The header stamp of its messages, (sec, nanosec): [`FrameKey::stamp`].
    pub stamp: (i32, u32),
    /// The intrinsics and the image size.
    pub camera: Camera,
    /// The initial detections, in the initial-pose file's order.
    pub detections: Vec<Detection>,
    /// Every instance of the label file.
    pub ground_truth: Vec<GroundTruth>,
    /// Meta-file instances that do not appear in the mask (skipped).
    pub meta_absent: usize,
    /// Converted without initial detections ([`load_ground_truth_frame`]): each entry of
    /// `detections` is a ground-truth instance's cloud and its `pose` that instance's
    /// ground truth, so the bag gets no `/georef/detections`.
    pub ground_truth_only: bool,
}

fn category_of(class_id: i64) -> Option<Category> {
    usize::try_from(class_id)
        .ok()?
        .checked_sub(1)
        .and_then(Category::from_index)
}

/// The files of one frame: `<root>/<list line>_{depth.png,mask.png,meta.txt,label.pkl}`.
pub struct FramePaths {
    /// `XXXX_depth.png`.
    pub depth: PathBuf,
    /// `XXXX_mask.png`.
    pub mask: PathBuf,
    /// `XXXX_meta.txt`.
    pub meta: PathBuf,
    /// `XXXX_label.pkl`.
    pub label: PathBuf,
}

impl FramePaths {
    /// The files of list line `rel` (e.g. `real_test/scene_1/0000`) under `root`.
    pub fn new(root: &Path, rel: &str) -> FramePaths {
        let base = root.join(rel.trim());
        let with = |suffix: &str| {
            let mut s = base.clone().into_os_string();
            s.push(suffix);
            PathBuf::from(s)
        };
        FramePaths {
            depth: with("_depth.png"),
            mask: with("_mask.png"),
            meta: with("_meta.txt"),
            label: with("_label.pkl"),
        }
    }
}

/// Reads and assembles one frame. `intrinsics` are (fx, fy, cx, cy); the image size
/// comes from the depth file.
pub fn load_frame(
    key: FrameKey,
    paths: &FramePaths,
    init: Vec<InitDetection>,
    intrinsics: [f64; 4],
) -> Result<Frame, FrameError> {
    let Loaded { stamp, depth, mask, camera, ground_truth, instance_areas, meta_absent } = load_common(key, paths, intrinsics)?;
    let mut detections = Vec::with_capacity(init.len());
    for (k, d) in init.into_iter().enumerate() {
        let seg = d
            .segmentation
            .decode_for(depth.width, depth.height)
            .map_err(|source| FrameError::Rle { index: k, source })?;
        let points = back_project(&seg.pixels, &depth, &camera);
        let paired = pair(d.obj_id, &seg.pixels, &mask, &instance_areas, &ground_truth);
        let p = &d.pose_est;
        detections.push(Detection {
            id: key.detection_id(k),
            class_id: d.obj_id,
            pose: PoseEstimate {
                rotation: Matrix3::new(
                    p[0][0], p[0][1], p[0][2], p[1][0], p[1][1], p[1][2], p[2][0], p[2][1], p[2][2],
                ),
                translation: Vector3::new(p[0][3], p[1][3], p[2][3]),
                size: Vector3::from(d.scale_est),
            },
            score: d.score,
            points,
            ground_truth: paired.map(|p| p.0),
            overlap: paired.map_or(0.0, |p| p.1),
        });
    }
    Ok(Frame {
        key,
        stamp,
        camera,
        detections,
        ground_truth,
        meta_absent,
        ground_truth_only: false,
    })
}

/// Reads one frame in ground-truth-only mode (the train split, which has no initial
/// poses): one cloud per ground-truth instance present in the mask, its instance
/// mask's pixels with depth, id `scene_N/XXXX/gt_<index>`. An instance absent from the
/// mask gets no cloud (its ground truth is still written).
pub fn load_ground_truth_frame(key: FrameKey, paths: &FramePaths, intrinsics: [f64; 4]) -> Result<Frame, FrameError> {
    let Loaded { stamp, depth, mask, camera, ground_truth, instance_areas, meta_absent } = load_common(key, paths, intrinsics)?;
    let detections = ground_truth
        .iter()
        .enumerate()
        .filter_map(|(i, g)| {
            let id = u8::try_from(g.instance_id).ok().filter(|&id| id < 255 && instance_areas[usize::from(id)] > 0)?;
            let seg: Vec<bool> = mask.ids.iter().map(|&m| m == id).collect();
            Some(Detection {
                id: format!("{key}/gt_{i}"),
                class_id: g.class_id,
                pose: g.pose,
                score: 1.0,
                points: back_project(&seg, &depth, &camera),
                ground_truth: Some(i),
                overlap: 1.0,
            })
        })
        .collect();
    Ok(Frame {
        key,
        stamp,
        camera,
        detections,
        ground_truth,
        meta_absent,
        ground_truth_only: true,
    })
}

/// What both modes read of a frame.
struct Loaded {
    stamp: (i32, u32),
    depth: DepthImage,
    mask: InstanceMask,
    camera: Camera,
    ground_truth: Vec<GroundTruth>,
    instance_areas: [usize; 256],
    meta_absent: usize,
}

fn load_common(key: FrameKey, paths: &FramePaths, intrinsics: [f64; 4]) -> Result<Loaded, FrameError> {
    let stamp = key.stamp().ok_or(FrameError::FrameNumber)?;
    let depth = depth::read_depth(&paths.depth)?;
    let mask = depth::read_mask(&paths.mask)?;
    if (mask.width, mask.height) != (depth.width, depth.height) {
        return Err(FrameError::MaskSize {
            mask_w: mask.width,
            mask_h: mask.height,
            depth_w: depth.width,
            depth_h: depth.height,
        });
    }
    let meta_text = std::fs::read_to_string(&paths.meta).map_err(|source| FrameError::Io {
        path: paths.meta.clone(),
        source,
    })?;
    let meta = meta::parse_meta(&meta_text).map_err(|source| FrameError::Meta {
        path: paths.meta.clone(),
        source,
    })?;
    let label_bytes = std::fs::read(&paths.label).map_err(|source| FrameError::Io {
        path: paths.label.clone(),
        source,
    })?;
    let labels = label::parse_label(&label_bytes).map_err(|source| FrameError::Label {
        path: paths.label.clone(),
        source,
    })?;

    let instance_areas = instance_areas(&mask);
    let meta_absent = meta
        .iter()
        .filter(|m| m.instance_id > 254 || instance_areas[m.instance_id as usize] == 0)
        .count();
    for l in &labels {
        if let Some(m) = meta.iter().find(|m| i64::from(m.instance_id) == l.instance_id) {
            if i64::from(m.class_id) != l.class_id {
                return Err(FrameError::ClassDisagrees {
                    path: paths.label.clone(),
                    instance_id: l.instance_id,
                    label_class: l.class_id,
                    meta_class: m.class_id,
                });
            }
        }
    }

    let camera = Camera {
        fx: intrinsics[0],
        fy: intrinsics[1],
        cx: intrinsics[2],
        cy: intrinsics[3],
        width: depth.width,
        height: depth.height,
    };
    let ground_truth: Vec<GroundTruth> = labels.into_iter().map(ground_truth_of).collect();
    Ok(Loaded { stamp, depth, mask, camera, ground_truth, instance_areas, meta_absent })
}

fn ground_truth_of(l: LabelInstance) -> GroundTruth {
    GroundTruth {
        instance_id: l.instance_id,
        class_id: l.class_id,
        model: l.model,
        pose: PoseEstimate {
            rotation: l.rotation,
            translation: l.translation,
            size: l.size,
        },
        handle_visible: l.handle_visible,
    }
}

/// Pixels per instance id.
fn instance_areas(mask: &InstanceMask) -> [usize; 256] {
    let mut a = [0usize; 256];
    for &id in &mask.ids {
        a[usize::from(id)] += 1;
    }
    a
}

/// The ground-truth instance (and the IoU) of the detection's class whose mask overlaps the
/// detection's mask best, if that IoU reaches [`PAIRING_IOU`]. Instance masks are
/// disjoint, so at most one instance can pass the threshold.
fn pair(
    class_id: i64,
    seg: &[bool],
    mask: &InstanceMask,
    areas: &[usize; 256],
    gt: &[GroundTruth],
) -> Option<(usize, f64)> {
    let mut inter = [0usize; 256];
    let mut seg_area = 0usize;
    for (&s, &id) in seg.iter().zip(&mask.ids) {
        if s {
            seg_area += 1;
            inter[usize::from(id)] += 1;
        }
    }
    gt.iter()
        .enumerate()
        .filter(|(_, g)| g.class_id == class_id)
        .filter_map(|(i, g)| {
            let id = usize::try_from(g.instance_id).ok().filter(|&id| id < 255)?;
            let union = seg_area + areas[id] - inter[id];
            let iou = if union == 0 {
                0.0
            } else {
                inter[id] as f64 / union as f64
            };
            (iou >= PAIRING_IOU).then_some((i, iou))
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// The mask's pixels with a depth reading, in row-major pixel order, back-projected
/// through pixel indices: x = (u − cx)·z/fx, y = (v − cy)·z/fy, z = depth/1000.
fn back_project(seg: &[bool], depth: &DepthImage, cam: &Camera) -> Vec<Point3<f32>> {
    let w = depth.width as usize;
    seg.iter()
        .zip(&depth.mm)
        .enumerate()
        .filter(|(_, (&s, &d))| s && d > 0)
        .map(|(i, (_, &d))| {
            let (u, v) = ((i % w) as f64, (i / w) as f64);
            let z = f64::from(d) / 1000.0;
            Point3::new(
                ((u - cam.cx) * z / cam.fx) as f32,
                ((v - cam.cy) * z / cam.fy) as f32,
                z as f32,
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_parse_print_and_stamp() {
        let k = FrameKey::parse("real_test/scene_3/0042").unwrap();
        assert_eq!(k, FrameKey { scene: 3, frame: 42 });
        assert_eq!(k.to_string(), "scene_3/0042");
        assert_eq!(k.detection_id(2), "scene_3/0042/2");
        assert_eq!(k.stamp(), Some((3004, 200_000_000)));
        assert_eq!(FrameKey::parse("scene_1/0000 ").unwrap().stamp(), Some((1000, 0)));
        assert!(FrameKey::parse("real_test/scene_x/0000").is_none());
        assert!(FrameKey::parse("0000").is_none());
        assert!(FrameKey::parse("scene_1/00a0").is_none());
        assert_eq!(
            FrameKey {
                scene: 1,
                frame: MAX_FRAME + 1
            }
            .stamp(),
            None
        );
    }

    #[test]
    fn back_projection_uses_pixel_indices() {
        let depth = DepthImage {
            width: 3,
            height: 2,
            mm: vec![0, 1000, 0, 0, 0, 2000],
        };
        let cam = Camera {
            fx: 2.0,
            fy: 4.0,
            cx: 1.0,
            cy: 0.5,
            width: 3,
            height: 2,
        };
        let seg = vec![true, true, false, false, true, true];
        let p = back_project(&seg, &depth, &cam);
        assert_eq!(p, vec![Point3::new(0.0, -0.125, 1.0), Point3::new(1.0, 0.25, 2.0)]);
    }
}
