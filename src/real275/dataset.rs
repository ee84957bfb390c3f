//! The frame list and the streaming loop: one frame read, handed on and dropped at a
//! time, bad frames skipped with their reason, a summary at the end.

use std::path::PathBuf;

use super::convert::{self, Frame, FrameError, FrameKey, FramePaths};
use super::init::{InitError, InitPoses};
use crate::geometry::Camera;

/// Why the conversion as a whole could not start.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The frame list could not be read.
    #[error("frame list {path}: {source}")]
    List {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: std::io::Error,
    },
    /// A line of the frame list is not `…/scene_N/XXXX`.
    #[error("frame list {path}, line {line}: {text:?} is not of the form real_test/scene_N/XXXX")]
    ListLine {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The line.
        text: String,
    },
    /// The initial-pose file could not be read.
    #[error(transparent)]
    Init(#[from] InitError),
}

/// What to convert.
#[derive(Debug, Clone)]
pub struct Options {
    /// The NOCS `REAL` directory (holding `test_list.txt` and `real_test/`).
    pub root: PathBuf,
    /// CATRE's initial-pose JSON; `None` converts in ground-truth-only mode (the
    /// train split): one cloud per ground-truth instance, cut by its instance mask,
    /// and no initial detections.
    pub init: Option<PathBuf>,
    /// The frame list; `<root>/test_list.txt` (with `init`) or `<root>/train_list.txt`
    /// (ground-truth-only) when `None`.
    pub list: Option<PathBuf>,
    /// Only these scene numbers (all when empty).
    pub scenes: Vec<u32>,
    /// At most this many frames (after the scene filter).
    pub limit: Option<usize>,
    /// fx, fy, cx, cy.
    pub intrinsics: [f64; 4],
}

impl Options {
    /// Options with the REAL275 intrinsics and every frame of the default list.
    pub fn new(root: impl Into<PathBuf>, init: impl Into<PathBuf>) -> Options {
        let c = Camera::REAL275;
        Options {
            root: root.into(),
            init: Some(init.into()),
            list: None,
            scenes: Vec::new(),
            limit: None,
            intrinsics: [c.fx, c.fy, c.cx, c.cy],
        }
    }
}

impl Options {
    /// Options for the train split (`<root>/train_list.txt`, ground truth only) with the
    /// REAL275 intrinsics.
    pub fn ground_truth_only(root: impl Into<PathBuf>) -> Options {
        let c = Camera::REAL275;
        Options {
            root: root.into(),
            init: None,
            list: None,
            scenes: Vec::new(),
            limit: None,
            intrinsics: [c.fx, c.fy, c.cx, c.cy],
        }
    }

    /// The frame list this conversion reads.
    pub fn list_path(&self) -> PathBuf {
        let default = if self.init.is_some() { "test_list.txt" } else { "train_list.txt" };
        self.list.clone().unwrap_or_else(|| self.root.join(default))
    }
}

/// A frame that was not converted, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// `scene_N/XXXX`.
    pub frame: String,
    /// The reason, naming the file.
    pub reason: String,
}

/// Totals of a conversion.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Summary {
    /// Frames selected from the list.
    pub frames_listed: usize,
    /// Frames written.
    pub frames_converted: usize,
    /// Initial detections written (in ground-truth-only mode: instance clouds).
    pub detections: usize,
    /// Detections whose mask held no point with depth (written, with an empty cloud).
    pub empty_clouds: usize,
    /// Detections whose initial rotation matrix is not a rotation (written as the
    /// nearest rotation; see [`super::convert::Detection::has_rotation`]).
    pub bad_rotations: usize,
    /// Detections paired with no ground truth.
    pub false_positives: usize,
    /// Ground-truth instances written.
    pub ground_truth: usize,
    /// Points in all clouds.
    pub points: u64,
    /// Meta-file instances absent from their mask (not an error; skipped).
    pub meta_absent: usize,
    /// Frames not converted.
    pub skipped: Vec<Skipped>,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "frames: {} converted of {} listed, {} skipped",
            self.frames_converted,
            self.frames_listed,
            self.skipped.len()
        )?;
        writeln!(
            f,
            "detections: {} ({} false positives, {} with an empty cloud); ground truth: {}",
            self.detections, self.false_positives, self.empty_clouds, self.ground_truth
        )?;
        write!(
            f,
            "points: {}; meta instances absent from the mask: {}",
            self.points, self.meta_absent
        )?;
        if self.bad_rotations > 0 {
            write!(
                f,
                "\ninitial rotations that are not rotations (written as the nearest one): {}",
                self.bad_rotations
            )?;
        }
        for s in &self.skipped {
            write!(f, "\nskipped {}: {}", s.frame, s.reason)?;
        }
        Ok(())
    }
}

/// The selected frames: (key, list line) in list order.
pub fn frame_list(opts: &Options) -> Result<Vec<(FrameKey, String)>, DatasetError> {
    let path = opts.list_path();
    let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::List {
        path: path.clone(),
        source,
    })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let key = FrameKey::parse(line).ok_or_else(|| DatasetError::ListLine {
            path: path.clone(),
            line: i + 1,
            text: line.to_string(),
        })?;
        if opts.scenes.is_empty() || opts.scenes.contains(&key.scene) {
            out.push((key, line.to_string()));
        }
    }
    if let Some(n) = opts.limit {
        out.truncate(n);
    }
    Ok(out)
}

/// Converts every selected frame, handing each to `sink` and then dropping it, so
/// memory holds one frame (plus the initial-pose JSON) at a time. `progress` is
/// called after each frame with the number done. A frame that fails to load is
/// skipped and recorded; an error from `sink` stops the conversion.
pub fn convert<E>(
    opts: &Options,
    mut sink: impl FnMut(&Frame) -> Result<(), E>,
    mut progress: impl FnMut(usize, usize),
) -> Result<Summary, ConvertError<E>> {
    let frames = frame_list(opts)?;
    let mut init = match &opts.init {
        Some(path) => Some(InitPoses::read(path).map_err(DatasetError::from)?),
        None => None,
    };
    let mut summary = Summary {
        frames_listed: frames.len(),
        ..Summary::default()
    };
    for (done, (key, rel)) in frames.iter().enumerate() {
        match load(opts, init.as_mut(), *key, rel) {
            Ok(frame) => {
                sink(&frame).map_err(ConvertError::Sink)?;
                summary.frames_converted += 1;
                summary.detections += frame.detections.len();
                summary.empty_clouds += frame.detections.iter().filter(|d| d.points.is_empty()).count();
                summary.false_positives += frame.detections.iter().filter(|d| d.ground_truth.is_none()).count();
                for d in frame.detections.iter().filter(|d| !d.has_rotation()) {
                    tracing::warn!(
                        "{}: the initial rotation is not a rotation; the bag holds the nearest one",
                        d.id
                    );
                    summary.bad_rotations += 1;
                }
                summary.ground_truth += frame.ground_truth.len();
                summary.points += frame.detections.iter().map(|d| d.points.len() as u64).sum::<u64>();
                summary.meta_absent += frame.meta_absent;
            }
            Err(e) => {
                tracing::warn!("skipping {key}: {e}");
                summary.skipped.push(Skipped {
                    frame: key.to_string(),
                    reason: e.to_string(),
                });
            }
        }
        progress(done + 1, frames.len());
    }
    Ok(summary)
}

fn load(opts: &Options, init: Option<&mut InitPoses>, key: FrameKey, rel: &str) -> Result<Frame, FrameError> {
    let paths = FramePaths::new(&opts.root, rel);
    match init {
        Some(init) => {
            let dets = init.take(&key.to_string()).ok_or(FrameError::NoInitEntry)??;
            convert::load_frame(key, &paths, dets, opts.intrinsics)
        }
        None => convert::load_ground_truth_frame(key, &paths, opts.intrinsics),
    }
}

/// Why [`convert`] stopped.
#[derive(Debug, thiserror::Error)]
pub enum ConvertError<E> {
    /// The inputs as a whole are unusable.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Writing a frame failed.
    #[error("writing the bag: {0}")]
    Sink(E),
}
