//! `georef synth`: render synthetic REAL275-like scenes into a replayable bag.
//!
//! Per frame (stamps 100 ms apart from `--start-sec`), on the replay layout's topics:
//! `/camera/camera_info`, `/georef/object_clouds` (one cloud per detection),
//! `/georef/detections` (initial poses from the noise model) and
//! `/georef/ground_truth` (score 1; for mugs `results[1]` is the hypothesis
//! `handle_visible` with score 1 or 0). A detection and its ground truth share an id,
//! `<frame>-<object>`. See docs/synth.md.
//!
//! With `--sequence MOTION` it renders camera sequences instead (30 Hz stamps): each
//! of `--sequences` static scenes is seen along a hand-held or robot-arm path, with
//! clouds and ground truth every frame and detections every `--detect-every`-th frame
//! (an empty Detection3DArray on the others, as docs/bag-layout.md asks of trackers'
//! inputs). Ids are `s<sequence>/o<object>`, stable across a sequence's frames.

use anyhow::{bail, Context};
use georef::bag::{BagWriter, Qos};
use georef::frame::{
    detection_message, ground_truth_message, GroundTruthObject, TOPIC_CAMERA_INFO, TOPIC_DETECTIONS,
    TOPIC_GROUND_TRUTH, TOPIC_OBJECT_CLOUDS,
};
use georef::msgs::builtin_interfaces::Time;
use georef::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray};
use georef::msgs::pointcloud::encode_xyz;
use georef::msgs::sensor_msgs::CameraInfo;
use georef::msgs::std_msgs::Header;
use georef::msgs::vision_msgs::Detection3DArray;
use georef::synth::sequence::{Motion, SequenceConfig, SequenceGenerator};
use georef::synth::{Frame, ModelLibrary, SceneConfig, SceneGenerator, Split};
use rayon::prelude::*;
use std::path::PathBuf;

/// The camera frame every message is expressed in.
const FRAME_ID: &str = "camera_color_optical_frame";
/// Stamps of consecutive frames are this far apart.
const FRAME_PERIOD_NS: u64 = 100_000_000;
/// Frames rendered in parallel before being written in order.
const BATCH: usize = 32;
/// The most frames one call writes (a bag of ~100 GB).
const MAX_FRAMES: u64 = 1_000_000;

/// Arguments of `georef synth`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Which instances appear: `train` or `test`.
    #[arg(long)]
    split: Split,
    /// Frames to render.
    #[arg(long)]
    frames: u64,
    /// The seed of everything random (same seed and options: the same bag).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The bag to write (overwritten).
    #[arg(long)]
    out: PathBuf,
    /// The directory with instances.json and the instance PLYs.
    #[arg(long, default_value_os_t = ModelLibrary::default_dir())]
    models: PathBuf,
    /// The first frame's stamp (seconds since the epoch).
    #[arg(long, default_value_t = 1_700_000_000)]
    start_sec: u32,
    /// Fewest objects per frame.
    #[arg(long, default_value_t = 3)]
    objects_min: usize,
    /// Most objects per frame.
    #[arg(long, default_value_t = 6)]
    objects_max: usize,
    /// Nearest object distance from the camera (m).
    #[arg(long, default_value_t = 0.4)]
    distance_min: f64,
    /// Farthest object distance from the camera (m).
    #[arg(long, default_value_t = 1.2)]
    distance_max: f64,
    /// Each object's cloud is subsampled to at most this many points.
    #[arg(long, default_value_t = 2000)]
    max_points: usize,
    /// A perfect sensor, exact masks and initial poses equal to the ground truth
    /// (the noise options below are then refused).
    #[arg(long)]
    no_noise: bool,
    /// Multiplies the depth noise std σ(z) = 1.5 mm + 2.5 mm/m²·(z − 0.4 m)².
    #[arg(long)]
    depth_noise_scale: Option<f64>,
    /// Probability of a missing depth pixel.
    #[arg(long)]
    dropout: Option<f64>,
    /// Probability that a pixel on a depth discontinuity is missing.
    #[arg(long)]
    edge_dropout: Option<f64>,
    /// Probability that a kept pixel on a depth discontinuity is a flying pixel.
    #[arg(long)]
    flying_pixels: Option<f64>,
    /// Depth quantisation step (mm).
    #[arg(long)]
    quantization_mm: Option<f64>,
    /// Probability of dilating a mask (radius 1–4 px).
    #[arg(long)]
    mask_dilate_prob: Option<f64>,
    /// Largest mask dilation radius (px).
    #[arg(long)]
    mask_dilate_max_px: Option<u32>,
    /// Probability of eroding a mask that was not dilated.
    #[arg(long)]
    mask_erode_prob: Option<f64>,
    /// Largest mask shift per axis (px).
    #[arg(long)]
    mask_shift_max_px: Option<u32>,
    /// Median initial rotation error (degrees).
    #[arg(long)]
    rot_median_deg: Option<f64>,
    /// Median initial translation error (cm).
    #[arg(long)]
    trans_median_cm: Option<f64>,
    /// Std of the relative initial size error shared by the axes.
    #[arg(long)]
    size_sigma: Option<f64>,
    /// Probability of an outlier initial estimate.
    #[arg(long)]
    outlier_prob: Option<f64>,
    /// Largest pull of the initial size towards the category's mean size (train
    /// instances), as a detector regresses sizes: 0 (default) to 1.
    #[arg(long)]
    size_pull: Option<f64>,
    /// Also draw each instance stretched: this many stretches per instance, each axis by
    /// a factor drawn log-uniformly within 1/(1 + spread)..1 + spread (`--size-spread`);
    /// x and z equally for bottles, bowls, cans and mugs. Calibrating on train instances
    /// of sizes they do not have shows what the refiner does to an object outside the
    /// train range, as REAL275's test instances are (docs/training.md, "Session 26").
    #[arg(long, default_value_t = 0)]
    size_variants: usize,
    /// The largest relative stretch of `--size-variants`.
    #[arg(long, default_value_t = 0.3, requires = "size_variants")]
    size_spread: f64,
    /// Render camera sequences moving `hand-held` or `robot-arm`-like around static
    /// scenes; `--frames` is then the frames of each sequence.
    #[arg(long)]
    sequence: Option<Motion>,
    /// Sequences (each its own scene and path), with `--sequence`.
    #[arg(long, default_value_t = 1, requires = "sequence")]
    sequences: u64,
    /// Publish detections on every N-th frame only, with `--sequence`.
    #[arg(long, default_value_t = 10, requires = "sequence")]
    detect_every: u64,
    /// Frame rate of a sequence, with `--sequence`.
    #[arg(long, default_value_t = 30.0, requires = "sequence")]
    fps: f64,
}

impl Args {
    /// The scene configuration these options describe.
    fn config(&self) -> anyhow::Result<SceneConfig> {
        if self.frames == 0 || self.frames > MAX_FRAMES {
            bail!("--frames {} must be between 1 and {MAX_FRAMES}", self.frames);
        }
        let mut cfg = if self.no_noise {
            let noise_options = [
                ("--depth-noise-scale", self.depth_noise_scale),
                ("--dropout", self.dropout),
                ("--edge-dropout", self.edge_dropout),
                ("--flying-pixels", self.flying_pixels),
                ("--quantization-mm", self.quantization_mm),
                ("--mask-dilate-prob", self.mask_dilate_prob),
                ("--mask-dilate-max-px", self.mask_dilate_max_px.map(f64::from)),
                ("--mask-erode-prob", self.mask_erode_prob),
                ("--mask-shift-max-px", self.mask_shift_max_px.map(f64::from)),
                ("--rot-median-deg", self.rot_median_deg),
                ("--trans-median-cm", self.trans_median_cm),
                ("--size-sigma", self.size_sigma),
                ("--outlier-prob", self.outlier_prob),
                ("--size-pull", self.size_pull),
            ];
            if let Some((name, _)) = noise_options.iter().find(|(_, v)| v.is_some()) {
                bail!("{name} contradicts --no-noise");
            }
            SceneConfig::noise_free(self.split, self.seed)
        } else {
            SceneConfig { split: self.split, seed: self.seed, ..SceneConfig::default() }
        };
        cfg.objects_min = self.objects_min;
        cfg.objects_max = self.objects_max;
        cfg.distance_min_m = self.distance_min;
        cfg.distance_max_m = self.distance_max;
        cfg.max_points = self.max_points;
        if let Some(k) = self.depth_noise_scale {
            if !(k.is_finite() && (0.0..=20.0).contains(&k)) {
                bail!("--depth-noise-scale {k} must be within 0..=20");
            }
            cfg.sensor.depth_sigma_base_m *= k;
            cfg.sensor.depth_sigma_quad *= k;
        }
        if let Some(p) = self.dropout {
            cfg.sensor.dropout = p;
        }
        if let Some(p) = self.edge_dropout {
            cfg.sensor.edge_dropout = p;
        }
        if let Some(p) = self.flying_pixels {
            cfg.sensor.flying_pixel_prob = p;
        }
        if let Some(q) = self.quantization_mm {
            cfg.sensor.quantization_m = q / 1000.0;
        }
        if let Some(p) = self.mask_dilate_prob {
            cfg.mask.dilate_prob = p;
        }
        if let Some(r) = self.mask_dilate_max_px {
            cfg.mask.dilate_max_px = r;
        }
        if let Some(p) = self.mask_erode_prob {
            cfg.mask.erode_prob = p;
        }
        if let Some(r) = self.mask_shift_max_px {
            cfg.mask.shift_max_px = r;
        }
        if let Some(d) = self.rot_median_deg {
            cfg.init.rot_median_deg = d;
        }
        if let Some(c) = self.trans_median_cm {
            cfg.init.trans_median_m = c / 100.0;
        }
        if let Some(s) = self.size_sigma {
            cfg.init.size_sigma = s;
        }
        if let Some(p) = self.outlier_prob {
            cfg.init.outlier_prob = p;
        }
        if let Some(p) = self.size_pull {
            cfg.init.size_pull = p;
        }
        cfg.instance_scales = instance_scales(self.size_variants, self.size_spread, self.seed)?;
        cfg.validate()?;
        Ok(cfg)
    }
}

/// `n` per-axis stretches, each factor log-uniform within 1/(1 + spread)..1 + spread,
/// drawn from `seed` (its own stream, so the scenes of a seed do not change with them).
fn instance_scales(n: usize, spread: f64, seed: u64) -> anyhow::Result<Vec<[f64; 3]>> {
    use rand::{Rng, SeedableRng};
    if !(spread.is_finite() && (0.0..=1.0).contains(&spread)) {
        bail!("--size-spread {spread} must be within 0..=1");
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(u64::MAX);
    let reach = (1.0 + spread).ln();
    Ok((0..n).map(|_| std::array::from_fn(|_| rng.random_range(-reach..=reach).exp())).collect())
}

/// The bag with the four input topics declared.
fn create_writer(args: &Args) -> anyhow::Result<BagWriter> {
    let mut writer = BagWriter::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let latched = Qos { durability: georef::bag::Durability::TransientLocal, depth: 1, ..Qos::default() };
    writer.add_topic::<CameraInfo>(TOPIC_CAMERA_INFO, &latched)?;
    writer.add_topic::<ObjectCloudArray>(TOPIC_OBJECT_CLOUDS, &Qos::default())?;
    writer.add_topic::<Detection3DArray>(TOPIC_DETECTIONS, &Qos::default())?;
    writer.add_topic::<Detection3DArray>(TOPIC_GROUND_TRUTH, &Qos::default())?;
    Ok(writer)
}

/// Runs `georef synth`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = args.config()?;
    let library = ModelLibrary::load(&args.models)
        .with_context(|| format!("loading the object models from {}", args.models.display()))?;
    if let Some(motion) = args.sequence {
        return run_sequences(&args, &library, cfg, motion);
    }
    let generator = SceneGenerator::new(&library, cfg)?;
    let mut writer = create_writer(&args)?;
    let progress = indicatif::ProgressBar::new(args.frames);
    let start_ns = u64::from(args.start_sec) * 1_000_000_000;
    let (mut detections, mut points) = (0usize, 0usize);
    let mut first = 0;
    while first < args.frames {
        let last = (first + BATCH as u64).min(args.frames);
        let frames: Vec<Frame> = (first..last).into_par_iter().map(|i| generator.frame(i)).collect();
        for frame in &frames {
            let stamp_ns = start_ns + frame.index * FRAME_PERIOD_NS;
            let header = Header { stamp: Time::from_nanos(stamp_ns), frame_id: FRAME_ID.to_string() };
            let msgs = frame_messages(frame, &header, &|k| format!("{}-{k}", frame.index), true);
            writer.write(TOPIC_CAMERA_INFO, stamp_ns, &msgs.camera_info)?;
            writer.write(TOPIC_OBJECT_CLOUDS, stamp_ns, &msgs.clouds)?;
            writer.write(TOPIC_DETECTIONS, stamp_ns, &msgs.detections)?;
            writer.write(TOPIC_GROUND_TRUTH, stamp_ns, &msgs.ground_truth)?;
            detections += frame.objects.len();
            points += frame.objects.iter().map(|o| o.points.len()).sum::<usize>();
        }
        progress.inc(last - first);
        first = last;
    }
    progress.finish_and_clear();
    writer.finish().with_context(|| format!("finishing {}", args.out.display()))?;
    eprintln!(
        "wrote {}: {} frames, {detections} detections, {points} points ({} split, seed {})",
        args.out.display(),
        args.frames,
        args.split,
        args.seed
    );
    Ok(())
}

/// One frame's messages.
struct FrameMessages {
    camera_info: CameraInfo,
    clouds: ObjectCloudArray,
    detections: Detection3DArray,
    ground_truth: Detection3DArray,
}

/// A frame's messages; `id` names object `k` of the frame, `detected` says whether its
/// detections are published (else the array is empty).
fn frame_messages(frame: &Frame, header: &Header, id: &dyn Fn(usize) -> String, detected: bool) -> FrameMessages {
    let objects = frame.objects.iter().enumerate();
    let clouds = objects.clone().map(|(k, o)| ObjectCloud { id: id(k), cloud: encode_xyz(header.clone(), &o.points) });
    let detections = objects
        .clone()
        .filter(|_| detected)
        .map(|(k, o)| detection_message(header, &id(k), o.category.name(), &o.initial, o.score));
    let ground_truth = objects.map(|(k, o)| {
        let truth = GroundTruthObject {
            id: id(k),
            class: o.category.name().to_string(),
            estimate: o.gt,
            handle_visible: o.handle_visible,
        };
        ground_truth_message(header, &truth)
    });
    FrameMessages {
        camera_info: CameraInfo::from_camera(header.clone(), &frame.camera),
        clouds: ObjectCloudArray { header: header.clone(), clouds: clouds.collect() },
        detections: Detection3DArray { header: header.clone(), detections: detections.collect() },
        ground_truth: Detection3DArray { header: header.clone(), detections: ground_truth.collect() },
    }
}

/// Stamps of a sequence's frames are this far apart at 30 Hz; sequences are
/// separated by a gap longer than any track age, so no track survives a scene change.
const SEQUENCE_GAP_NS: u64 = 5_000_000_000;

/// `georef synth --sequence`: `--sequences` camera sequences of `--frames` frames.
fn run_sequences(args: &Args, library: &ModelLibrary, cfg: SceneConfig, motion: Motion) -> anyhow::Result<()> {
    if args.frames > georef::synth::sequence::MAX_SEQUENCE_FRAMES || args.sequences == 0 || args.sequences > 10_000 {
        bail!("--sequences {} must be within 1..=10000", args.sequences);
    }
    if args.frames.saturating_mul(args.sequences) > MAX_FRAMES {
        bail!("--frames × --sequences must be at most {MAX_FRAMES}");
    }
    let mut writer = create_writer(args)?;
    let progress = indicatif::ProgressBar::new(args.frames * args.sequences);
    let period_ns = (1e9 / args.fps).round() as u64;
    let mut stamp0 = u64::from(args.start_sec) * 1_000_000_000;
    let (mut detections, mut points, mut tracked) = (0usize, 0usize, 0usize);
    for k in 0..args.sequences {
        let seq = SequenceConfig { motion, fps: args.fps, detect_every: args.detect_every, index: k };
        let generator = SequenceGenerator::new(library, cfg.clone(), seq)?;
        let mut first = 0;
        while first < args.frames {
            let last = (first + BATCH as u64).min(args.frames);
            let frames: Vec<_> = (first..last).into_par_iter().map(|i| generator.frame(i)).collect();
            for f in &frames {
                let stamp_ns = stamp0 + f.frame.index * period_ns;
                let header = Header { stamp: Time::from_nanos(stamp_ns), frame_id: FRAME_ID.to_string() };
                let objects = &f.frame.objects;
                let msgs = frame_messages(&f.frame, &header, &|i| format!("s{k}/o{}", objects[i].slot), f.detected);
                writer.write(TOPIC_CAMERA_INFO, stamp_ns, &msgs.camera_info)?;
                writer.write(TOPIC_OBJECT_CLOUDS, stamp_ns, &msgs.clouds)?;
                writer.write(TOPIC_DETECTIONS, stamp_ns, &msgs.detections)?;
                writer.write(TOPIC_GROUND_TRUTH, stamp_ns, &msgs.ground_truth)?;
                detections += msgs.detections.detections.len();
                tracked += objects.len() - msgs.detections.detections.len();
                points += objects.iter().map(|o| o.points.len()).sum::<usize>();
            }
            progress.inc(last - first);
            first = last;
        }
        let m = generator.motion_stats(args.frames);
        progress.suspend(|| {
            eprintln!(
                "sequence {k}: {} objects, camera {:.3} m/s mean ({:.3} max), {:.1} deg/s mean ({:.1} max)",
                generator.objects(),
                m.mean_linear,
                m.max_linear,
                m.mean_angular,
                m.max_angular
            )
        });
        stamp0 += args.frames * period_ns + SEQUENCE_GAP_NS;
    }
    progress.finish_and_clear();
    writer.finish().with_context(|| format!("finishing {}", args.out.display()))?;
    eprintln!(
        "wrote {}: {} sequences ({motion}) of {} frames at {} Hz, {detections} detections, {tracked} clouds without detection, {points} points ({} split, seed {})",
        args.out.display(),
        args.sequences,
        args.frames,
        args.fps,
        args.split,
        args.seed
    );
    Ok(())
}
