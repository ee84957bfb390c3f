//! `georef replay`: bag → frames → refiner → output bag (+ metrics).
//!
//! The input is streamed: memory holds the pairer's bounded buffer of incomplete
//! frames and, when ground truth is present, the few numbers per detection the metrics
//! need. Every input message is copied to the output; each frame adds
//! `/georef/refined`, one `/georef/status` per detection and `/georef/markers`, logged
//! at the log time of the input message that completed the frame. Input messages on
//! those three topics (a bag that was replayed before) are replaced, not copied.
//! With [`ReplayOptions::tracking`] clouds without detection are tracked
//! ([`crate::track`]), exactly as the node's `tracking` parameter does.

use crate::bag::{BagError, BagInput, BagMessage, BagWriter, Damage};
use crate::eval::{evaluate, FrameEval, GroundTruth, Metrics, Prediction};
use crate::frame::{
    frame_outputs, parse_detection, parse_ground_truth, Frame, Pairer, TOPIC_CAMERA_INFO,
    TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_MARKERS, TOPIC_OBJECT_CLOUDS, TOPIC_REFINED,
    TOPIC_STATUS,
};
use crate::geometry::{Category, PoseEstimate};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::{ObjectCloudArray, STATUS_CODES};
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::vision_msgs::Detection3DArray;
use crate::refine::{PoseRefiner, RefineOptions};
use crate::status::StatusCode;
use crate::track::{TrackPlan, Tracker, TrackerConfig};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;

/// How to replay.
#[derive(Debug, Clone, Copy)]
pub struct ReplayOptions {
    /// Refiner options (iterations, seed) for every frame.
    pub refine: RefineOptions,
    /// Incomplete frames the pairer may hold before giving up on the oldest.
    pub max_pending: usize,
    /// Tracking mode ([`crate::track`]) with these limits; `None`: detections only.
    pub tracking: Option<TrackerConfig>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            refine: RefineOptions::default(),
            max_pending: 64,
            tracking: None,
        }
    }
}

/// What a replay did.
#[derive(Debug, Default)]
pub struct ReplaySummary {
    /// Input messages read (all copied, except those counted in `replaced`).
    pub messages: u64,
    /// Input messages on the output topics (from an earlier replay), left out of the output.
    pub replaced: u64,
    /// Frames handed to the refiner (with at least one refinable detection).
    pub frames_refined: u64,
    /// Statuses written, per code.
    pub status_counts: BTreeMap<u8, u64>,
    /// Input messages on our topics that did not decode, with the reason of the first few.
    pub undecodable: u64,
    /// The first few decode problems (topic, reason).
    pub problems: Vec<String>,
    /// Damage found in the input (damaged chunks, a file cut short): everything else
    /// was replayed, and the output is complete for what could be read.
    pub damage: Vec<Damage>,
    /// The metrics, initial poses then after each iteration, when ground truth was present.
    pub metrics: Option<Vec<(String, Metrics)>>,
    /// Ground-truth entries that could not be used (unknown class, bad pose).
    pub ground_truth_skipped: u64,
}

impl ReplaySummary {
    /// The count of one status code.
    pub fn count(&self, code: StatusCode) -> u64 {
        self.status_counts.get(&(code as u8)).copied().unwrap_or(0)
    }

    /// A human-readable report: counts per status code, problems, metrics table.
    pub fn report(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let total: u64 = self.status_counts.values().sum();
        let _ = writeln!(
            s,
            "{} input messages, {} frames refined, {} statuses",
            self.messages, self.frames_refined, total
        );
        for code in STATUS_CODES {
            let n = self.count(code);
            if n > 0 {
                let _ = writeln!(s, "  {:<16} {n}", code.name());
            }
        }
        if self.replaced > 0 {
            let _ = writeln!(
                s,
                "{} messages of an earlier run's output topics replaced",
                self.replaced
            );
        }
        if self.undecodable > 0 {
            let _ = writeln!(
                s,
                "{} input messages could not be decoded:",
                self.undecodable
            );
            for p in &self.problems {
                let _ = writeln!(s, "  {p}");
            }
        }
        if self.ground_truth_skipped > 0 {
            let _ = writeln!(
                s,
                "{} ground-truth entries skipped (unknown class or unusable pose)",
                self.ground_truth_skipped
            );
        }
        if !self.damage.is_empty() {
            let _ = writeln!(
                s,
                "WARNING: the input bag is damaged; everything else was processed:"
            );
            for d in &self.damage {
                let _ = writeln!(s, "  {d}");
            }
        }
        if let Some(rows) = &self.metrics {
            let refs: Vec<(&str, &Metrics)> = rows.iter().map(|(l, m)| (l.as_str(), m)).collect();
            let _ = writeln!(s, "\nNOCS metrics (mean over the six categories, %):");
            s += &crate::eval::table_rows(&refs);
            if let Some((label, last)) = rows.last() {
                let _ = writeln!(s, "\nper category, {label}:");
                s += &last.table();
            }
        }
        s
    }
}

/// Errors that stop a replay (the output cannot be written or the input opened);
/// everything else becomes a status or a note in the summary.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Reading or writing a bag failed.
    #[error(transparent)]
    Bag(#[from] BagError),
}

/// Per-frame data kept for the metrics.
#[derive(Default)]
struct EvalFrame {
    gt: Option<Vec<GroundTruth>>,
    /// Initial predictions with their ids (detections, then tracked clouds).
    initial: Vec<(String, Prediction)>,
    /// Refined trajectories by detection id.
    trajectories: HashMap<String, Vec<PoseEstimate>>,
}

struct Run<'a> {
    refiner: &'a dyn PoseRefiner,
    options: ReplayOptions,
    out: BagWriter,
    summary: ReplaySummary,
    eval: BTreeMap<Time, EvalFrame>,
    tracker: Option<Tracker>,
}

const MAX_PROBLEMS: usize = 10;

impl Run<'_> {
    fn problem(&mut self, msg: &BagMessage, e: BagError) {
        self.summary.undecodable += 1;
        if self.summary.problems.len() < MAX_PROBLEMS {
            self.summary.problems.push(format!("{}: {e}", msg.topic()));
        }
    }

    fn frames(&mut self, frames: Vec<Frame>, log_time: u64) -> Result<(), ReplayError> {
        for mut frame in frames {
            let plan = match &mut self.tracker {
                Some(t) => t.seed(&mut frame),
                None => TrackPlan::default(),
            };
            let mut results = match (&frame.camera, frame.detections.is_empty()) {
                (Some(camera), false) => {
                    let start = Instant::now();
                    let r = match &self.tracker {
                        Some(t) => t.refine(&*self.refiner, camera, &frame.detections, &plan, &self.options.refine, usize::MAX),
                        None => self.refiner.refine_batch(camera, &frame.detections, &self.options.refine),
                    };
                    self.summary.frames_refined += 1;
                    (r, start.elapsed())
                }
                _ => (Vec::new(), std::time::Duration::ZERO),
            };
            if let Some(t) = &mut self.tracker {
                t.update(&frame, &plan, &mut results.0);
            }
            let mut out = frame_outputs(&frame, &results.0, results.1);
            Tracker::annotate(&plan, &mut out);
            if let Some(ev) = self.eval.get_mut(&frame.header.stamp) {
                // Tracked clouds are predictions too, seeded from their track.
                for (det, score) in frame.detections.iter().zip(&frame.scores) {
                    if plan.frames_since_detection(&det.id).is_none() {
                        continue;
                    }
                    if let Ok(category) = det.class.parse::<Category>() {
                        let p = Prediction {
                            category,
                            pose: det.initial,
                            score: *score,
                        };
                        ev.initial.push((det.id.clone(), p));
                    }
                }
                for r in results.0.iter().flatten() {
                    ev.trajectories.insert(r.id.clone(), r.trajectory.clone());
                }
            }
            self.out.write(TOPIC_REFINED, log_time, &out.refined)?;
            for s in &out.statuses {
                *self.summary.status_counts.entry(s.code).or_insert(0) += 1;
                self.out.write(TOPIC_STATUS, log_time, s)?;
            }
            self.out.write(TOPIC_MARKERS, log_time, &out.markers)?;
        }
        Ok(())
    }

    fn message(&mut self, pairer: &mut Pairer, msg: BagMessage) -> Result<(), ReplayError> {
        let t = msg.log_time();
        match msg.topic() {
            TOPIC_CAMERA_INFO => match msg.decode::<CameraInfo>() {
                Ok(info) => {
                    let frames = pairer.push_camera_info(&info);
                    self.frames(frames, t)?;
                }
                Err(e) => self.problem(&msg, e),
            },
            TOPIC_OBJECT_CLOUDS => match msg.decode::<ObjectCloudArray>() {
                Ok(c) => {
                    let frames = pairer.push_clouds(c);
                    self.frames(frames, t)?;
                }
                Err(e) => self.problem(&msg, e),
            },
            TOPIC_DETECTIONS => match msg.decode::<Detection3DArray>() {
                Ok(d) => {
                    let ev = self.eval.entry(d.header.stamp).or_default();
                    ev.initial = d
                        .detections
                        .iter()
                        .filter_map(|det| parse_detection(det).ok())
                        .filter_map(|p| {
                            let category = p.class.parse::<Category>().ok()?;
                            Some((
                                p.id,
                                Prediction {
                                    category,
                                    pose: p.estimate,
                                    score: p.score,
                                },
                            ))
                        })
                        .collect();
                    let frames = pairer.push_detections(d);
                    self.frames(frames, t)?;
                }
                Err(e) => self.problem(&msg, e),
            },
            TOPIC_GROUND_TRUTH => match msg.decode::<Detection3DArray>() {
                Ok(g) => {
                    let (objects, failures) = parse_ground_truth(&g);
                    self.summary.ground_truth_skipped += failures.len() as u64;
                    let mut gt = Vec::new();
                    for o in objects {
                        match o.class.parse::<Category>() {
                            // A mug whose visibility is not stated is scored strictly.
                            Ok(category) => gt.push(GroundTruth {
                                category,
                                pose: o.estimate,
                                handle_visible: o.handle_visible.unwrap_or(true),
                            }),
                            Err(_) => self.summary.ground_truth_skipped += 1,
                        }
                    }
                    self.eval.entry(g.header.stamp).or_default().gt = Some(gt);
                }
                Err(e) => self.problem(&msg, e),
            },
            // Outputs of an earlier run are replaced by this run's, not duplicated.
            TOPIC_REFINED | TOPIC_STATUS | TOPIC_MARKERS => {
                self.summary.replaced += 1;
                return Ok(());
            }
            _ => {}
        }
        self.out.copy(&msg)?;
        Ok(())
    }

    /// The metrics rows; detections that were not refined keep their initial pose in
    /// every row, so the rows differ only by what refinement changed.
    fn metrics(&self) -> Option<Vec<(String, Metrics)>> {
        let annotated: Vec<(&Time, &EvalFrame, &Vec<GroundTruth>)> = self
            .eval
            .iter()
            .filter_map(|(t, e)| e.gt.as_ref().map(|gt| (t, e, gt)))
            .collect();
        if annotated.is_empty() {
            return None;
        }
        // A chained refiner (`georef+icp`) takes more steps than `iterations`.
        let longest = annotated.iter().flat_map(|(_, e, _)| e.trajectories.values().map(|t| t.len().saturating_sub(1))).max();
        let iterations = longest.unwrap_or(0).max(self.options.refine.iterations);
        let mut rows = Vec::with_capacity(iterations + 1);
        for step in 0..=iterations {
            let frames: Vec<FrameEval> = annotated
                .iter()
                .map(|(t, e, gt)| FrameEval {
                    id: format!("{}.{:09}", t.sec, t.nanosec),
                    gt: (*gt).clone(),
                    pred: e
                        .initial
                        .iter()
                        .map(|(id, p)| {
                            let pose = e
                                .trajectories
                                .get(id)
                                .and_then(|tr| tr.get(step.min(tr.len().saturating_sub(1))))
                                .copied()
                                .unwrap_or(p.pose);
                            Prediction { pose, ..*p }
                        })
                        .collect(),
                })
                .collect();
            let label = if step == 0 {
                "initial".to_string()
            } else {
                format!("iteration {step}")
            };
            rows.push((label, evaluate(&frames)));
        }
        Some(rows)
    }
}

/// Replays `input` (an MCAP file or a rosbag2 directory) through `refiner` into
/// `output` (a rosbag2 directory unless it ends in `.mcap`). The output is written under
/// a temporary name and put in place only when complete; an output that is the input
/// (however spelled) is refused before anything is written. `progress` is called now
/// and then with (bytes read, input size).
pub fn replay(
    input: &Path,
    output: &Path,
    refiner: &dyn PoseRefiner,
    options: &ReplayOptions,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReplaySummary, ReplayError> {
    let bag = BagInput::open(input)?;
    let mut inputs: Vec<&Path> = bag.files().iter().map(|f| f.as_path()).collect();
    inputs.push(input);
    crate::atomic::refuse_overwriting(&inputs, output).map_err(BagError::from)?;
    let size = bag.size();
    let mut messages = bag.messages();
    let mut run = Run {
        refiner,
        options: *options,
        out: BagWriter::create_for(output)?,
        summary: ReplaySummary::default(),
        eval: BTreeMap::new(),
        tracker: options.tracking.map(Tracker::new),
    };
    let mut pairer = Pairer::new(options.max_pending);
    let mut last_time = 0;
    while let Some(item) = messages.next() {
        match item {
            Ok(msg) => {
                run.summary.messages += 1;
                last_time = last_time.max(msg.log_time());
                run.message(&mut pairer, msg)?;
                progress(messages.bytes_read(), size);
            }
            Err(d) => run.summary.damage.push(d),
        }
    }
    let rest = pairer.finish();
    run.frames(rest, last_time)?;
    run.summary.metrics = run.metrics();
    progress(size, size);
    let Run {
        out, mut summary, ..
    } = run;
    out.finish()?;
    summary.problems.truncate(MAX_PROBLEMS);
    Ok(summary)
}
