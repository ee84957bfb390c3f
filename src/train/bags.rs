//! Training samples from recorded bags (files or rosbag2 directories; `georef record`, `ros2 bag record`, the REAL275
//! converter, `georef synth`): every object cloud of `/georef/object_clouds` whose id
//! has an entry in the `/georef/ground_truth` array of the same stamp.
//!
//! A bag can be larger than memory, so nothing is loaded up front: [`BagSet::open`]
//! reads each bag once through its MCAP chunk index and keeps, per usable object, where
//! its cloud lies (file, chunk, message) and its ground truth (a few hundred bytes);
//! a draw reads that one chunk again, decodes that one message and keeps nothing.
//! Objects that cannot be used are counted by [`SkipReason`], never fatal.

use super::batch::Sample;
use super::data::is_symmetric;
use super::trainer::SampleSource;
use crate::bag::DEFAULT_RECORD_LIMIT;
use crate::frame::{parse_detection, parse_ground_truth, TOPIC_CAMERA_INFO, TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_OBJECT_CLOUDS};
use crate::geometry::{Category, PoseEstimate};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::ObjectCloudArray;
use crate::msgs::pointcloud::decode_xyz;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::vision_msgs::Detection3DArray;
use crate::msgs::{from_cdr, RosMessage};
use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions, ReadOrder};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use nalgebra::Point3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Fewest finite points a cloud must have to be trained on.
pub const MIN_POINTS: usize = 10;

/// Fewest of a cloud's points that must lie within its ground truth's ball (radius
/// `max(0.6 |s|, 5 cm)` around the centre, the refiner's own window, doubled): fewer
/// means the cloud belongs to another object or the annotation is wrong.
pub const MIN_POINTS_NEAR_TRUTH: usize = 10;

/// Why an object (or a whole message) of a bag is not trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkipReason {
    /// The cloud's frame has no `/georef/ground_truth` message with its stamp.
    NoGroundTruth,
    /// The frame has ground truth, but no entry with the cloud's id.
    IdMismatch,
    /// The ground-truth entry is unusable: no hypothesis, no rotation, unknown class,
    /// or a size that is not positive and finite.
    BadGroundTruth,
    /// The cloud does not decode, or has fewer than [`MIN_POINTS`] finite points.
    BrokenCloud,
    /// Fewer than [`MIN_POINTS_NEAR_TRUTH`] points lie near the ground truth.
    CloudAwayFromTruth,
    /// A whole `/georef/object_clouds` message does not decode (counted once per message).
    UndecodableClouds,
    /// A whole `/georef/ground_truth` or `/georef/detections` message does not decode
    /// (counted once per message; its frame's clouds then count as `no_ground_truth`).
    UndecodableTruth,
}

impl SkipReason {
    /// The name used in logs and `data.json`.
    pub fn name(self) -> &'static str {
        match self {
            SkipReason::NoGroundTruth => "no_ground_truth",
            SkipReason::IdMismatch => "id_mismatch",
            SkipReason::BadGroundTruth => "bad_ground_truth",
            SkipReason::BrokenCloud => "broken_cloud",
            SkipReason::CloudAwayFromTruth => "cloud_away_from_truth",
            SkipReason::UndecodableClouds => "undecodable_clouds",
            SkipReason::UndecodableTruth => "undecodable_truth",
        }
    }
}

impl std::fmt::Display for SkipReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What one bag (a file, or a rosbag2 directory of MCAP files) contributes.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BagReport {
    /// The bag as given.
    pub path: PathBuf,
    /// Its MCAP files.
    pub files: Vec<PathBuf>,
    /// Usable objects (training samples).
    pub samples: usize,
    /// Usable objects per category name.
    pub per_category: BTreeMap<String, usize>,
    /// Objects (or messages) not used, by reason.
    pub skipped: BTreeMap<SkipReason, usize>,
    /// Ground-truth entries with no cloud of their id (not an error: a detector may miss).
    pub truth_without_cloud: usize,
    /// The distinct focal lengths (fx, fy) of the bag's usable camera_info messages
    /// (at most [`MAX_CAMERAS`]): the translation update is in pixels, so a run must
    /// train with its data's camera.
    pub cameras: Vec<[f64; 2]>,
}

/// The most distinct cameras a [`BagReport`] lists.
pub const MAX_CAMERAS: usize = 8;

impl BagReport {
    fn add_camera(&mut self, fx: f64, fy: f64) {
        let same = |c: &[f64; 2]| (c[0] - fx).abs() <= 1e-6 * fx && (c[1] - fy).abs() <= 1e-6 * fy;
        if !self.cameras.iter().any(same) && self.cameras.len() < MAX_CAMERAS {
            self.cameras.push([fx, fy]);
        }
    }
}

/// Why a bag cannot be indexed at all.
#[derive(Debug, thiserror::Error)]
pub enum BagSetError {
    /// File system trouble.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP layer failed.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: mcap::McapError,
    },
    /// The file has no summary section (chunk index), e.g. a recording that was cut
    /// short; reading samples on demand needs one.
    #[error("{0}: the MCAP file has no summary (chunk index); rewrite it (e.g. `mcap recover`) to train on it")]
    NoIndex(PathBuf),
    /// The path is neither an MCAP file nor a rosbag2 directory of them.
    #[error("{path}: {source}")]
    NotABag {
        /// The path given.
        path: PathBuf,
        /// Why.
        source: crate::bag::BagError,
    },
    /// No bag yielded a single sample.
    #[error("no usable sample in {0}")]
    Empty(String),
    /// A sample changed between indexing and reading (the file was rewritten).
    #[error("{path}: chunk {chunk} no longer holds the indexed message; was the bag rewritten during training?")]
    Changed {
        /// The file.
        path: PathBuf,
        /// The chunk's index in the summary.
        chunk: usize,
    },
}

/// The MCAP files of a bag argument: the file itself, or those a rosbag2 directory's
/// `metadata.yaml` lists ([`crate::bag::BagInput`]).
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>, BagSetError> {
    let input = crate::bag::BagInput::open(path).map_err(|source| BagSetError::NotABag { path: path.to_path_buf(), source })?;
    Ok(input.files().to_vec())
}

/// The (device, inode) pairs of a bag's files: two bags overlap when they share one,
/// whatever the paths say (links, `./`, a directory and a file inside it).
pub fn file_identities(path: &Path) -> Result<Vec<(u64, u64)>, BagSetError> {
    use std::os::unix::fs::MetadataExt;
    bag_files(path)?
        .into_iter()
        .map(|f| {
            let m = std::fs::metadata(&f).map_err(|source| BagSetError::Io { path: f.clone(), source })?;
            Ok((m.dev(), m.ino()))
        })
        .collect()
}

/// Where an object's cloud lies, and its ground truth.
#[derive(Debug, Clone)]
struct Entry {
    file: u32,
    chunk: u32,
    /// Position among the chunk's `/georef/object_clouds` messages.
    message: u32,
    /// Position in the message's cloud array.
    object: u32,
    category: Category,
    symmetric: bool,
    gt: PoseEstimate,
    /// The bag's own initial estimate (its `/georef/detections` entry of the same id),
    /// when indexed with [`BagSet::open_with_initial`].
    initial: Option<PoseEstimate>,
}

/// One MCAP file: its summary (channels, chunk index) and a handle to read chunks.
struct McapFile {
    path: PathBuf,
    bag: usize,
    summary: mcap::Summary,
    file: Mutex<File>,
}

impl McapFile {
    fn open(path: &Path, bag: usize) -> Result<McapFile, BagSetError> {
        let io = |source| BagSetError::Io { path: path.to_path_buf(), source };
        let mcap_err = |source| BagSetError::Mcap { path: path.to_path_buf(), source };
        let mut file = File::open(path).map_err(io)?;
        let size = file.metadata().map_err(io)?.len();
        let mut reader = SummaryReader::new_with_options(
            SummaryReaderOptions::default().with_file_size(size).with_record_length_limit(DEFAULT_RECORD_LIMIT),
        );
        while let Some(event) = reader.next_event() {
            match event.map_err(mcap_err)? {
                SummaryReadEvent::ReadRequest(n) => {
                    let got = file.read(reader.insert(n)).map_err(io)?;
                    reader.notify_read(got);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    let pos = file.seek(to).map_err(io)?;
                    reader.notify_seeked(pos);
                }
            }
        }
        let summary = reader.finish().filter(|s| !s.chunk_indexes.is_empty()).ok_or_else(|| BagSetError::NoIndex(path.to_path_buf()))?;
        Ok(McapFile { path: path.to_path_buf(), bag, summary, file: Mutex::new(file) })
    }

    /// Calls `f(topic, data)` for each message of `topics` in chunk `chunk`, in file order.
    fn read_chunk(&self, chunk: usize, topics: &[&str], mut f: impl FnMut(&str, &[u8])) -> Result<(), BagSetError> {
        let mcap_err = |source| BagSetError::Mcap { path: self.path.clone(), source };
        let io = |source| BagSetError::Io { path: self.path.clone(), source };
        let Some(index) = self.summary.chunk_indexes.get(chunk) else {
            return Err(BagSetError::Changed { path: self.path.clone(), chunk });
        };
        // A summary holding only this chunk makes the indexed reader ask for exactly it.
        let one = mcap::Summary { chunk_indexes: vec![index.clone()], channels: self.summary.channels.clone(), ..Default::default() };
        let options = IndexedReaderOptions::new()
            .with_order(ReadOrder::File)
            .include_topics(topics.iter().copied())
            .with_record_length_limit(DEFAULT_RECORD_LIMIT);
        let mut reader = IndexedReader::new_with_options(&one, options).map_err(mcap_err)?;
        let mut buf = Vec::new();
        while let Some(event) = reader.next_event() {
            match event.map_err(mcap_err)? {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    let mut file = self.file.lock().map_err(|_| io(std::io::Error::other("poisoned file lock")))?;
                    file.seek(SeekFrom::Start(offset)).map_err(io)?;
                    buf.resize(length, 0);
                    file.read_exact(&mut buf).map_err(io)?;
                    drop(file);
                    reader.insert_chunk_record_data(offset, &buf).map_err(mcap_err)?;
                }
                IndexedReadEvent::Message { header, data } => {
                    if let Some(ch) = self.summary.channels.get(&header.channel_id) {
                        f(&ch.topic, data);
                    }
                }
            }
        }
        Ok(())
    }

    /// Whether the channel of `topic` carries `M` in CDR (a topic with another type is
    /// skipped by [`decode`]).
    fn carries<M: RosMessage>(&self, topic: &str) -> bool {
        self.summary.channels.values().any(|c| {
            c.topic == topic && c.message_encoding == crate::bag::MESSAGE_ENCODING && c.schema.as_ref().is_some_and(|s| s.name == M::ros_name())
        })
    }
}

/// A frame's ground truth, keyed by object id, plus the bag's initial estimates.
#[derive(Default)]
struct FrameTruth {
    objects: HashMap<String, Result<(Category, bool, PoseEstimate), ()>>,
    initial: HashMap<String, PoseEstimate>,
}

/// Every usable object of a set of bags, readable one at a time.
pub struct BagSet {
    files: Vec<McapFile>,
    entries: Vec<Entry>,
    reports: Vec<BagReport>,
    drawn: Vec<AtomicU64>,
}

impl BagSet {
    /// Indexes `bags` (files or rosbag2 directories of MCAP files).
    pub fn open(bags: &[PathBuf]) -> Result<BagSet, BagSetError> {
        Self::index(bags, false)
    }

    /// [`BagSet::open`], also keeping each object's initial estimate from the bag's
    /// `/georef/detections` (the detector's, so a validation set scores like the benchmark).
    pub fn open_with_initial(bags: &[PathBuf]) -> Result<BagSet, BagSetError> {
        Self::index(bags, true)
    }

    fn index(bags: &[PathBuf], with_initial: bool) -> Result<BagSet, BagSetError> {
        let mut set = BagSet { files: Vec::new(), entries: Vec::new(), reports: Vec::new(), drawn: Vec::new() };
        for (b, bag) in bags.iter().enumerate() {
            let paths = bag_files(bag)?;
            let mut report = BagReport { path: bag.clone(), files: paths.clone(), ..BagReport::default() };
            for path in &paths {
                let file = McapFile::open(path, b)?;
                let fi = set.files.len() as u32;
                index_file(&file, fi, with_initial, &mut set.entries, &mut report)?;
                set.files.push(file);
            }
            set.reports.push(report);
            set.drawn.push(AtomicU64::new(0));
        }
        if set.entries.is_empty() {
            let names: Vec<String> = bags.iter().map(|b| b.display().to_string()).collect();
            return Err(BagSetError::Empty(names.join(", ")));
        }
        Ok(set)
    }

    /// Usable samples over all bags.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there is none (never true for a set [`BagSet::open`] returned).
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// What each bag contributes, in the order given.
    pub fn reports(&self) -> &[BagReport] {
        &self.reports
    }

    /// How many draws each bag has served so far, in the order given.
    pub fn drawn(&self) -> Vec<u64> {
        self.drawn.iter().map(|d| d.load(Ordering::Relaxed)).collect()
    }

    /// Reads sample `i` (in index order) from its bag.
    pub fn sample(&self, i: usize) -> Result<Sample, BagSetError> {
        let e = &self.entries[i];
        let file = &self.files[e.file as usize];
        let changed = || BagSetError::Changed { path: file.path.clone(), chunk: e.chunk as usize };
        let mut seen = 0u32;
        let mut points = None;
        file.read_chunk(e.chunk as usize, &[TOPIC_OBJECT_CLOUDS], |_, data| {
            if seen == e.message {
                points = from_cdr::<ObjectCloudArray>(data)
                    .ok()
                    .and_then(|m| m.clouds.into_iter().nth(e.object as usize))
                    .and_then(|c| decode_xyz(&c.cloud).ok())
                    .map(finite);
            }
            seen += 1;
        })?;
        let points = points.filter(|p| p.len() >= MIN_POINTS).ok_or_else(changed)?;
        Ok(Sample { category: e.category, symmetric: e.symmetric, points, gt: e.gt })
    }

    /// Up to `max` samples spread over the whole set (a seeded choice), each with an
    /// initial estimate: the bag's own detection when indexed with
    /// [`BagSet::open_with_initial`] and present, else drawn by `draw_initial`.
    pub fn held_out(
        &self,
        max: usize,
        seed: u64,
        mut draw_initial: impl FnMut(&PoseEstimate, Category, &mut ChaCha8Rng) -> PoseEstimate,
    ) -> Result<Vec<(Sample, PoseEstimate)>, BagSetError> {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut picks = rand::seq::index::sample(&mut rng, self.len(), max.min(self.len())).into_vec();
        // Index order reads each chunk's samples together.
        picks.sort_unstable();
        picks
            .into_iter()
            .map(|i| {
                let s = self.sample(i)?;
                let init = self.entries[i].initial.unwrap_or_else(|| draw_initial(&s.gt, s.category, &mut rng));
                Ok((s, init))
            })
            .collect()
    }

    /// Samples that carry the bag's own initial estimate.
    pub fn initial_count(&self) -> usize {
        self.entries.iter().filter(|e| e.initial.is_some()).count()
    }
}

impl SampleSource for BagSet {
    fn draw(&self, rng: &mut ChaCha8Rng) -> anyhow::Result<Sample> {
        let i = rng.random_range(0..self.entries.len());
        let s = self.sample(i)?;
        self.drawn[self.files[self.entries[i].file as usize].bag].fetch_add(1, Ordering::Relaxed);
        Ok(s)
    }
}

/// The finite points of a decoded cloud (PointCloud2 marks missing readings with NaN).
fn finite(points: Vec<Point3<f32>>) -> Vec<Point3<f32>> {
    points.into_iter().filter(|p| p.coords.iter().all(|c| c.is_finite())).collect()
}

/// Whether enough of `points` lie near the ground truth.
fn near_truth(points: &[Point3<f32>], gt: &PoseEstimate) -> bool {
    let r = 2.0 * (0.6 * gt.size.norm()).max(0.05);
    points.iter().filter(|p| (p.coords.cast::<f64>() - gt.translation).norm() < r).count() >= MIN_POINTS_NEAR_TRUTH
}

/// A usable ground-truth entry: its category, symmetry and pose.
fn usable_truth(class: &str, estimate: &PoseEstimate, handle_visible: Option<bool>) -> Option<(Category, bool, PoseEstimate)> {
    let category: Category = class.parse().ok()?;
    let finite_pose = estimate.translation.iter().chain(estimate.rotation.iter()).all(|v| v.is_finite());
    let size_ok = estimate.size.iter().all(|&v| v.is_finite() && v > 0.0);
    // A mug without the hypothesis counts as handle visible, as in the metrics.
    (finite_pose && size_ok).then(|| (category, is_symmetric(category, Some(handle_visible.unwrap_or(true))), *estimate))
}

/// Indexes one MCAP file: pass 1 reads the (small) ground truth and detections by
/// stamp, pass 2 the clouds, which are checked and forgotten.
fn index_file(file: &McapFile, fi: u32, with_initial: bool, entries: &mut Vec<Entry>, report: &mut BagReport) -> Result<(), BagSetError> {
    let mut truth: BTreeMap<Time, FrameTruth> = BTreeMap::new();
    let gt_ok = file.carries::<Detection3DArray>(TOPIC_GROUND_TRUTH);
    let det_ok = with_initial && file.carries::<Detection3DArray>(TOPIC_DETECTIONS);
    let clouds_ok = file.carries::<ObjectCloudArray>(TOPIC_OBJECT_CLOUDS);
    let chunks = file.summary.chunk_indexes.len();
    if gt_ok {
        let topics: &[&str] =
            if det_ok { &[TOPIC_GROUND_TRUTH, TOPIC_DETECTIONS, TOPIC_CAMERA_INFO] } else { &[TOPIC_GROUND_TRUTH, TOPIC_CAMERA_INFO] };
        for c in 0..chunks {
            file.read_chunk(c, topics, |topic, data| {
                if topic == TOPIC_CAMERA_INFO {
                    if let Some(cam) = from_cdr::<CameraInfo>(data).ok().and_then(|m| m.camera().ok()) {
                        report.add_camera(cam.fx, cam.fy);
                    }
                    return;
                }
                let Ok(msg) = from_cdr::<Detection3DArray>(data) else {
                    skip(SkipReason::UndecodableTruth, report);
                    return;
                };
                let frame = truth.entry(msg.header.stamp).or_default();
                if topic == TOPIC_GROUND_TRUTH {
                    let (objects, failures) = parse_ground_truth(&msg);
                    for f in failures {
                        frame.objects.insert(f.id, Err(()));
                    }
                    for o in objects {
                        let usable = usable_truth(&o.class, &o.estimate, o.handle_visible).ok_or(());
                        frame.objects.insert(o.id, usable);
                    }
                } else {
                    for d in &msg.detections {
                        if let Ok(p) = parse_detection(d) {
                            frame.initial.insert(p.id, p.estimate);
                        }
                    }
                }
            })?;
        }
    }
    if !clouds_ok {
        return Ok(());
    }
    let mut matched = 0usize;
    for c in 0..chunks {
        let mut message = 0u32;
        file.read_chunk(c, &[TOPIC_OBJECT_CLOUDS], |_, data| {
            let m = message;
            message += 1;
            let Ok(msg) = from_cdr::<ObjectCloudArray>(data) else {
                skip(SkipReason::UndecodableClouds, report);
                return;
            };
            let frame = truth.get(&msg.header.stamp);
            for (k, cloud) in msg.clouds.iter().enumerate() {
                let Some(frame) = frame else {
                    skip(SkipReason::NoGroundTruth, report);
                    continue;
                };
                let (category, symmetric, gt) = match frame.objects.get(&cloud.id) {
                    None => {
                        skip(SkipReason::IdMismatch, report);
                        continue;
                    }
                    Some(Err(())) => {
                        matched += 1;
                        skip(SkipReason::BadGroundTruth, report);
                        continue;
                    }
                    Some(Ok(t)) => *t,
                };
                matched += 1;
                let points = match decode_xyz(&cloud.cloud) {
                    Ok(p) => finite(p),
                    Err(_) => Vec::new(),
                };
                if points.len() < MIN_POINTS {
                    skip(SkipReason::BrokenCloud, report);
                    continue;
                }
                if !near_truth(&points, &gt) {
                    skip(SkipReason::CloudAwayFromTruth, report);
                    continue;
                }
                report.samples += 1;
                *report.per_category.entry(category.name().to_string()).or_default() += 1;
                entries.push(Entry {
                    file: fi,
                    chunk: c as u32,
                    message: m,
                    object: k as u32,
                    category,
                    symmetric,
                    gt,
                    initial: frame.initial.get(&cloud.id).copied(),
                });
            }
        })?;
    }
    let truth_entries: usize = truth.values().map(|f| f.objects.len()).sum();
    report.truth_without_cloud += truth_entries.saturating_sub(matched);
    Ok(())
}

fn skip(reason: SkipReason, report: &mut BagReport) {
    *report.skipped.entry(reason).or_default() += 1;
}
