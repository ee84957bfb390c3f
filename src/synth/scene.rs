//! Scenes: objects resting on a table, seen by a REAL275-like depth camera.

use crate::geometry::{Camera, Category, PoseEstimate};
use crate::synth::model::{ModelError, ModelLibrary, ObjectModel, Split, MAX_INSTANCE_SCALE, MAX_LID_TURN_DEG, MIN_INSTANCE_SCALE};
use crate::synth::noise::{check_probability, InitNoise, MaskNoise, SensorNoise};
use crate::synth::render::{self, split_label, Placed, Plane, Render, Viewport};
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Objects are placed within this radius (metres) of the table point the camera looks at.
pub const PLACEMENT_RADIUS_M: f64 = 0.35;
/// Footprints of neighbouring objects keep at least this gap (metres).
pub const FOOTPRINT_GAP_M: f64 = 0.005;
/// An object's centre projects at least this many pixels inside the image.
pub const IMAGE_MARGIN_PX: f64 = 30.0;
/// Table pixels farther than this (metres) are beyond the sensor's range.
pub const MAX_RANGE_M: f64 = 3.0;
/// A mug's handle is visible when at least this fraction of its handle surfels is the
/// front-most surface of some pixel.
pub const HANDLE_VISIBLE_FRACTION: f64 = 0.2;
/// Camera roll is uniform within ± this (degrees): hand-held cameras are not level.
pub const MAX_ROLL_DEG: f64 = 5.0;

/// Why a scene configuration is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// A parameter is out of range.
    #[error("invalid scene configuration: {0}")]
    Config(String),
    /// The split has no model to draw from.
    #[error("the model library has no {0} instance")]
    EmptySplit(Split),
}

/// Everything that defines a synthetic data set; with the same config (and models)
/// frame `i` is always the same.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SceneConfig {
    /// Which instances appear.
    pub split: Split,
    /// Fewest objects placed per frame.
    pub objects_min: usize,
    /// Most objects placed per frame.
    pub objects_max: usize,
    /// Nearest object centre distance from the camera (metres).
    pub distance_min_m: f64,
    /// Farthest object centre distance from the camera (metres).
    pub distance_max_m: f64,
    /// Lowest camera elevation above the table plane (degrees).
    pub elevation_min_deg: f64,
    /// Highest camera elevation (degrees).
    pub elevation_max_deg: f64,
    /// The depth camera.
    pub camera: Camera,
    /// Surfel radius as a multiple of the local point spacing.
    pub splat_scale: f32,
    /// Depth sensor noise.
    pub sensor: SensorNoise,
    /// Segmentation-mask perturbation.
    pub mask: MaskNoise,
    /// Initial-estimate noise.
    pub init: InitNoise,
    /// Each object's cloud is randomly subsampled to at most this many points.
    pub max_points: usize,
    /// Objects whose cloud has fewer points (heavily occluded, off-image) are dropped
    /// from the frame, ground truth included.
    pub min_points: usize,
    /// The seed of everything random.
    pub seed: u64,
    /// Lid turns (degrees, see [`ObjectModel::with_lid_turned`]) that make more laptops of
    /// each laptop: an object drawn is one of its instance's lid angles (its own or one of
    /// these), so the categories keep their shares. Empty: the instances as they are.
    #[serde(default)]
    pub laptop_lid_deg: Vec<f64>,
    /// Per-axis stretches (see [`ObjectModel::with_scale`]) that make more instances of
    /// every instance, drawn like the lid turns: an object drawn is its instance as it is
    /// or one of these stretches of it. Empty: the instances' own sizes.
    #[serde(default)]
    pub instance_scales: Vec<[f64; 3]>,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            split: Split::Test,
            objects_min: 3,
            objects_max: 6,
            distance_min_m: 0.4,
            distance_max_m: 1.2,
            elevation_min_deg: 20.0,
            elevation_max_deg: 70.0,
            camera: Camera::REAL275,
            splat_scale: 1.0,
            sensor: SensorNoise::default(),
            mask: MaskNoise::default(),
            init: InitNoise::default(),
            max_points: 2000,
            min_points: 50,
            seed: 0,
            laptop_lid_deg: Vec::new(),
            instance_scales: Vec::new(),
        }
    }
}

impl SceneConfig {
    /// The defaults with a perfect sensor, exact masks and initial poses equal to the
    /// ground truth.
    pub fn noise_free(split: Split, seed: u64) -> Self {
        SceneConfig {
            split,
            seed,
            sensor: SensorNoise::none(),
            mask: MaskNoise::none(),
            init: InitNoise::none(),
            ..SceneConfig::default()
        }
    }

    /// Checks every parameter, naming the first bad one.
    pub fn validate(&self) -> Result<(), SceneError> {
        let bad = |m: String| Err(SceneError::Config(m));
        if self.objects_min == 0 || self.objects_min > self.objects_max || self.objects_max > 64 {
            return bad(format!(
                "objects per frame {}..={} must satisfy 1 <= min <= max <= 64",
                self.objects_min, self.objects_max
            ));
        }
        if !(self.distance_min_m.is_finite()
            && self.distance_max_m.is_finite()
            && 0.1 <= self.distance_min_m
            && self.distance_min_m < self.distance_max_m
            && self.distance_max_m <= 10.0)
        {
            return bad(format!(
                "distance range {}..{} m must satisfy 0.1 <= min < max <= 10",
                self.distance_min_m, self.distance_max_m
            ));
        }
        if !(5.0 <= self.elevation_min_deg && self.elevation_min_deg <= self.elevation_max_deg && self.elevation_max_deg <= 89.0)
        {
            return bad(format!(
                "elevation range {}..{} degrees must satisfy 5 <= min <= max <= 89",
                self.elevation_min_deg, self.elevation_max_deg
            ));
        }
        let c = &self.camera;
        if !(c.fx > 0.0 && c.fy > 0.0 && c.fx.is_finite() && c.fy.is_finite() && c.cx.is_finite() && c.cy.is_finite())
            || c.width == 0
            || c.height == 0
            || c.width > 8192
            || c.height > 8192
        {
            return bad(format!("camera {c:?} needs positive finite focal lengths and 1..=8192 pixels per side"));
        }
        if !(self.splat_scale.is_finite() && 0.3 <= self.splat_scale && self.splat_scale <= 3.0) {
            return bad(format!("splat scale {} must be within 0.3..=3", self.splat_scale));
        }
        let s = &self.sensor;
        for (name, v) in [("depth_sigma_base_m", s.depth_sigma_base_m), ("depth_sigma_quad", s.depth_sigma_quad)] {
            if !(v.is_finite() && (0.0..=0.1).contains(&v)) {
                return bad(format!("sensor noise {name} = {v} must be within 0..=0.1"));
            }
        }
        if !(s.edge_jump_m.is_finite() && s.edge_jump_m > 0.0) {
            return bad(format!("sensor noise edge_jump_m = {} must be > 0", s.edge_jump_m));
        }
        if !(s.quantization_m.is_finite() && (0.0..=0.05).contains(&s.quantization_m)) {
            return bad(format!("sensor quantization_m = {} must be within 0..=0.05", s.quantization_m));
        }
        let m = &self.mask;
        for (name, p) in [
            ("sensor dropout", s.dropout),
            ("sensor flying_pixel_prob", s.flying_pixel_prob),
            ("sensor edge_dropout", s.edge_dropout),
            ("mask dilate_prob", m.dilate_prob),
            ("mask erode_prob", m.erode_prob),
            ("mask shift_prob", m.shift_prob),
        ] {
            check_probability(name, p).map_err(SceneError::Config)?;
        }
        for (name, v) in [("dilate_max_px", m.dilate_max_px), ("erode_max_px", m.erode_max_px), ("shift_max_px", m.shift_max_px)]
        {
            if v > 32 {
                return bad(format!("mask noise {name} = {v} must be at most 32 pixels"));
            }
        }
        self.init.validate().map_err(SceneError::Config)?;
        if self.laptop_lid_deg.len() > 16 {
            return bad(format!("{} laptop lid turns; at most 16", self.laptop_lid_deg.len()));
        }
        if let Some(d) = self.laptop_lid_deg.iter().find(|d| !(d.is_finite() && d.abs() <= MAX_LID_TURN_DEG)) {
            return bad(format!("laptop lid turn {d}° must be within ±{MAX_LID_TURN_DEG}°"));
        }
        if self.instance_scales.len() > 16 {
            return bad(format!("{} instance scales; at most 16", self.instance_scales.len()));
        }
        if let Some(f) = self.instance_scales.iter().flatten().find(|f| !(f.is_finite() && (MIN_INSTANCE_SCALE..=MAX_INSTANCE_SCALE).contains(*f))) {
            return bad(format!("instance scale {f} must be within {MIN_INSTANCE_SCALE}..={MAX_INSTANCE_SCALE}"));
        }
        if self.max_points == 0 || self.min_points > self.max_points || self.max_points > 1_000_000 {
            return bad(format!(
                "cloud points {}..={} must satisfy min <= max, 1 <= max <= 1000000",
                self.min_points, self.max_points
            ));
        }
        Ok(())
    }
}

/// One object of a frame: the truth, what the sensor saw, and the initial estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    /// The instance name.
    pub instance: String,
    /// Its index in the scene's placement order: the same object in every frame of a
    /// sequence ([`crate::synth::sequence`]), whichever objects are in view.
    pub slot: usize,
    /// Its category.
    pub category: Category,
    /// The ground-truth pose and size (size = the instance's `size_m`).
    pub gt: PoseEstimate,
    /// For mugs, whether the handle is visible in this view; `None` otherwise.
    pub handle_visible: Option<bool>,
    /// The object's segmented cloud (camera frame, metres), outliers included.
    pub points: Vec<Point3<f32>>,
    /// Pixels where the object is the front-most surface (before sensor noise).
    pub visible_pixels: usize,
    /// The initial estimate from the [`InitNoise`] model.
    pub initial: PoseEstimate,
    /// A detector-like confidence: `1 − 0.25·exp(−mask pixels / 4000)`.
    pub score: f64,
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The frame's index in its data set.
    pub index: u64,
    /// The camera.
    pub camera: Camera,
    /// The measured depth image (row-major, metres, `NaN` where missing).
    pub depth: Vec<f32>,
    /// The objects that survived occlusion and the image border, in placement order.
    pub objects: Vec<SceneObject>,
}

/// A view of a single object without a scene: what a training step needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// The object's measured points (camera frame, metres).
    pub points: Vec<Point3<f32>>,
    /// For mugs, whether the handle is visible; `None` otherwise.
    pub handle_visible: Option<bool>,
    /// Pixels the object covers.
    pub visible_pixels: usize,
}

/// Generates frames of one [`SceneConfig`] from a model library.
#[derive(Debug, Clone)]
pub struct SceneGenerator {
    config: SceneConfig,
    models: Vec<ObjectModel>,
    /// Per instance of the split, the indices in `models` of its variants (itself first).
    instances: Vec<Vec<usize>>,
    /// The train instances' mean size per category (class-id order), for the initial
    /// estimates' size pull.
    mean_size: Option<Vec<[f64; 3]>>,
}

impl SceneGenerator {
    /// Takes the config's split from `library`; refuses a bad config or an empty split.
    pub fn new(library: &ModelLibrary, config: SceneConfig) -> Result<SceneGenerator, SceneError> {
        config.validate()?;
        let split: Vec<ObjectModel> = library.split(config.split).into_iter().cloned().collect();
        if split.is_empty() {
            return Err(SceneError::EmptySplit(config.split));
        }
        let mut models = Vec::new();
        let mut instances = Vec::new();
        for m in split {
            let turns = if m.category == Category::Laptop { config.laptop_lid_deg.as_slice() } else { &[] };
            let config_error = |e: ModelError| SceneError::Config(e.to_string());
            let mut variants = turns.iter().map(|&d| m.with_lid_turned(d).map_err(config_error)).collect::<Result<Vec<_>, _>>()?;
            for scale in &config.instance_scales {
                variants.push(m.with_scale(Vector3::from(*scale)).map_err(config_error)?);
            }
            let first = models.len();
            models.push(m);
            models.extend(variants);
            instances.push((first..models.len()).collect());
        }
        let mean_size = library.mean_sizes(Split::Train);
        if config.init.size_pull > 0.0 && mean_size.is_none() {
            return Err(SceneError::Config("a size pull needs a train instance of every category".into()));
        }
        Ok(SceneGenerator { config, models, instances, mean_size })
    }

    /// The configuration.
    pub fn config(&self) -> &SceneConfig {
        &self.config
    }

    /// The models frames are drawn from.
    pub fn models(&self) -> &[ObjectModel] {
        &self.models
    }

    /// Frame `index`: a pure function of the seed and the index, so frames can be
    /// generated in any order or in parallel.
    pub fn frame(&self, index: u64) -> Frame {
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        rng.set_stream(index);
        let world = self.place(&mut rng);
        let (r_cw, centre) = self.pick_camera(&world, &mut rng);
        self.view(index, &world, &r_cw, &centre, &mut rng)
    }

    /// Objects upright on the table (world z up), random yaw, non-overlapping
    /// footprints: (model index, rotation, position) in placement order.
    pub(crate) fn place<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<WorldObject> {
        let cfg = &self.config;
        let wanted = rng.random_range(cfg.objects_min..=cfg.objects_max);
        let n = self.instances.len();
        let instances: Vec<usize> = if wanted <= n {
            rand::seq::index::sample(rng, n, wanted).into_vec()
        } else {
            (0..wanted).map(|_| rng.random_range(0..n)).collect()
        };
        // A variant is drawn only where there is a choice, so a config without variants
        // draws exactly the frames it always drew.
        let picks: Vec<usize> = instances
            .into_iter()
            .map(|i| match self.instances[i].as_slice() {
                [only] => *only,
                variants => variants[rng.random_range(0..variants.len())],
            })
            .collect();
        let mut placed_world: Vec<WorldObject> = Vec::new();
        for mi in picks {
            let m = &self.models[mi];
            let radius = m.footprint_radius() as f64;
            let yaw = rng.random_range(0.0..std::f64::consts::TAU);
            for _ in 0..200 {
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                let d = PLACEMENT_RADIUS_M * rng.random::<f64>().sqrt();
                let p = Vector3::new(d * a.cos(), d * a.sin(), -(m.bottom_y() as f64));
                let free = placed_world.iter().all(|(j, _, q)| {
                    let rj = self.models[*j].footprint_radius() as f64;
                    (p.xy() - q.xy()).norm() >= radius + rj + FOOTPRINT_GAP_M
                });
                if free {
                    // Object y (symmetry axis) -> world z; object x -> world x; z -> -y.
                    let upright = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
                    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix() * upright;
                    placed_world.push((mi, r, p));
                    break;
                }
            }
        }
        placed_world
    }

    /// The camera (world-to-camera rotation, centre): looking at the objects' centroid
    /// from a random elevation, azimuth and distance; the attempt that keeps the most
    /// objects in range wins.
    fn pick_camera<R: Rng + ?Sized>(&self, placed_world: &[WorldObject], rng: &mut R) -> (Matrix3<f64>, Vector3<f64>) {
        let cfg = &self.config;
        let centroid = placed_world.iter().map(|(_, _, p)| p).sum::<Vector3<f64>>() / placed_world.len().max(1) as f64;
        let mut best: Option<(usize, Matrix3<f64>, Vector3<f64>)> = None;
        for _ in 0..50 {
            let elev = rng.random_range(cfg.elevation_min_deg..=cfg.elevation_max_deg).to_radians();
            let azim = rng.random_range(0.0..std::f64::consts::TAU);
            let roll = rng.random_range(-MAX_ROLL_DEG..=MAX_ROLL_DEG).to_radians();
            let dist = rng.random_range(cfg.distance_min_m..cfg.distance_max_m);
            let look = centroid + Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), 0.0);
            let centre = look + dist * Vector3::new(elev.cos() * azim.cos(), elev.cos() * azim.sin(), elev.sin());
            let r_cw = look_at(&look, &centre, roll);
            let kept = self.in_view_count(placed_world, &r_cw, &centre);
            if best.as_ref().is_none_or(|b| kept > b.0) {
                best = Some((kept, r_cw, centre));
            }
            if kept == placed_world.len() {
                break;
            }
        }
        let (_, r_cw, centre) = best.unwrap_or((0, Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0)));
        (r_cw, centre)
    }

    /// How many of the objects a camera keeps within range and inside the image margin.
    pub(crate) fn in_view_count(&self, placed_world: &[WorldObject], r_cw: &Matrix3<f64>, centre: &Vector3<f64>) -> usize {
        placed_world.iter().filter(|(_, _, p)| in_view(&self.config, &(r_cw * (p - centre)))).count()
    }

    /// Renders the placed objects from one camera (world-to-camera rotation `r_cw`,
    /// centre `centre`), with the sensor, mask and initial-estimate noise drawn from `rng`.
    pub(crate) fn view<R: Rng + ?Sized>(
        &self,
        index: u64,
        placed_world: &[WorldObject],
        r_cw: &Matrix3<f64>,
        centre: &Vector3<f64>,
        rng: &mut R,
    ) -> Frame {
        let cfg = &self.config;
        let camera = cfg.camera;
        let instances: Vec<(usize, &ObjectModel, Matrix3<f64>, Vector3<f64>)> = placed_world
            .iter()
            .enumerate()
            .map(|(slot, (mi, r, p))| (slot, &self.models[*mi], r_cw * r, r_cw * (p - centre)))
            .filter(|(_, _, _, t)| in_view(cfg, t))
            .collect();
        let placed: Vec<Placed<'_>> = instances
            .iter()
            .map(|(_, m, r, t)| Placed { surfels: &m.surfels, rotation: *r, translation: *t })
            .collect();
        let up = r_cw * Vector3::z();
        let table = Plane { normal: up, offset: up.dot(&(r_cw * -centre)) };
        let full = Viewport::full(&camera);
        let rendered = render::render(&camera, full, Some(&table), &placed, cfg.splat_scale, MAX_RANGE_M);
        let depth = cfg.sensor.apply(&rendered, rng);

        let mut objects = Vec::new();
        for (oi, (p, (slot, model, _, _))) in placed.iter().zip(&instances).enumerate() {
            let model: &ObjectModel = model;
            let visible = object_pixels(&rendered, oi);
            let handle_visible = handle_visibility(model, &rendered, oi);
            let (points, mask_pixels) = masked_cloud(cfg, &camera, &rendered, &depth, oi, rng);
            let gt = PoseEstimate { rotation: p.rotation, translation: p.translation, size: model.size };
            let mean = self.mean_size.as_ref().map(|m| Vector3::from(m[model.category.index()]));
            let initial = cfg.init.sample(&gt, mean.as_ref(), rng);
            if points.len() < cfg.min_points.max(1) || visible < cfg.min_points {
                continue;
            }
            objects.push(SceneObject {
                instance: model.name.clone(),
                slot: *slot,
                category: model.category,
                gt,
                handle_visible,
                points,
                visible_pixels: visible,
                initial,
                score: 1.0 - 0.25 * (-(mask_pixels as f64) / 4000.0).exp(),
            });
        }
        Frame { index, camera, depth, objects }
    }
}

/// A placed object in the world frame (z up): model index, rotation, position.
pub(crate) type WorldObject = (usize, Matrix3<f64>, Vector3<f64>);

/// The world-to-camera rotation of a camera at `centre` looking at `look` (OpenCV
/// optical frame, image rows along the world's down), rolled by `roll` radians.
pub(crate) fn look_at(look: &Vector3<f64>, centre: &Vector3<f64>, roll: f64) -> Matrix3<f64> {
    let forward = (look - centre).normalize();
    let right = forward.cross(&Vector3::z()).normalize();
    let down = forward.cross(&right);
    let r_cw = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
    Rotation3::from_axis_angle(&Vector3::z_axis(), roll).matrix() * r_cw
}

/// Whether an object centre (camera frame) is within the distance range and projects
/// inside the image margin.
fn in_view(cfg: &SceneConfig, t: &Vector3<f64>) -> bool {
    let c = &cfg.camera;
    let d = t.norm();
    if !(cfg.distance_min_m..=cfg.distance_max_m).contains(&d) || t.z <= 0.0 {
        return false;
    }
    let u = c.fx * t.x / t.z + c.cx;
    let v = c.fy * t.y / t.z + c.cy;
    (IMAGE_MARGIN_PX..=c.width as f64 - IMAGE_MARGIN_PX).contains(&u)
        && (IMAGE_MARGIN_PX..=c.height as f64 - IMAGE_MARGIN_PX).contains(&v)
}

/// Pixels where object `oi` is the front-most surface.
fn object_pixels(r: &Render, oi: usize) -> usize {
    r.label.iter().filter(|&&l| split_label(l).is_some_and(|(o, _)| o == oi)).count()
}

/// For a mug, whether enough handle surfels win a pixel; `None` for other categories.
fn handle_visibility(model: &ObjectModel, r: &Render, oi: usize) -> Option<bool> {
    if model.category != Category::Mug {
        return None;
    }
    let total = model.handle.iter().filter(|&&h| h).count();
    if total == 0 {
        return Some(false);
    }
    let mut seen = vec![false; model.surfels.points.len()];
    for &l in &r.label {
        if let Some((o, s)) = split_label(l) {
            if o == oi {
                seen[s] = true;
            }
        }
    }
    let shown = seen.iter().zip(&model.handle).filter(|(s, h)| **s && **h).count();
    Some(shown as f64 >= HANDLE_VISIBLE_FRACTION * total as f64)
}

/// Back-projects the measured depth under object `oi`'s perturbed mask; returns the
/// (subsampled) cloud and the mask's pixel count.
fn masked_cloud<R: Rng + ?Sized>(
    cfg: &SceneConfig,
    camera: &Camera,
    r: &Render,
    depth: &[f32],
    oi: usize,
    rng: &mut R,
) -> (Vec<Point3<f32>>, usize) {
    let w = r.viewport.width as usize;
    let h = r.viewport.height as usize;
    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (usize::MAX, 0, usize::MAX, 0);
    for (i, &l) in r.label.iter().enumerate() {
        if split_label(l).is_some_and(|(o, _)| o == oi) {
            let (x, y) = (i % w, i / w);
            x_lo = x_lo.min(x);
            x_hi = x_hi.max(x);
            y_lo = y_lo.min(y);
            y_hi = y_hi.max(y);
        }
    }
    if x_lo > x_hi {
        return (Vec::new(), 0);
    }
    let margin = (cfg.mask.dilate_max_px + cfg.mask.shift_max_px + 1) as usize;
    let (x0, y0) = (x_lo.saturating_sub(margin), y_lo.saturating_sub(margin));
    let (x1, y1) = ((x_hi + margin).min(w - 1), (y_hi + margin).min(h - 1));
    let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
    let mut mask = vec![false; cw * ch];
    for y in 0..ch {
        for x in 0..cw {
            let l = r.label[(y0 + y) * w + x0 + x];
            mask[y * cw + x] = split_label(l).is_some_and(|(o, _)| o == oi);
        }
    }
    cfg.mask.perturb(&mut mask, cw, ch, rng);
    let mut points = Vec::new();
    let mut pixels = 0;
    for y in 0..ch {
        for x in 0..cw {
            if !mask[y * cw + x] {
                continue;
            }
            pixels += 1;
            let (u, v) = (x0 + x + r.viewport.x0 as usize, y0 + y + r.viewport.y0 as usize);
            let z = depth[(y0 + y) * w + x0 + x];
            if z.is_finite() {
                points.push(back_project(camera, u, v, z));
            }
        }
    }
    (subsample(points, cfg.max_points, rng), pixels)
}

/// The camera-frame point seen at pixel (u, v) with depth z.
pub fn back_project(camera: &Camera, u: usize, v: usize, z: f32) -> Point3<f32> {
    Point3::new(
        ((u as f64 - camera.cx) / camera.fx) as f32 * z,
        ((v as f64 - camera.cy) / camera.fy) as f32 * z,
        z,
    )
}

/// A random subset of at most `max` points, kept in their original (raster) order.
fn subsample<R: Rng + ?Sized>(points: Vec<Point3<f32>>, max: usize, rng: &mut R) -> Vec<Point3<f32>> {
    if points.len() <= max {
        return points;
    }
    let mut keep = rand::seq::index::sample(rng, points.len(), max).into_vec();
    keep.sort_unstable();
    keep.into_iter().map(|i| points[i]).collect()
}

/// Renders one object alone at a pose (no table, no neighbours, exact mask) and
/// returns what the sensor sees of it: the light entry for training, which draws its
/// own poses.
pub fn observe<R: Rng + ?Sized>(
    model: &ObjectModel,
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    camera: &Camera,
    sensor: &SensorNoise,
    max_points: usize,
    rng: &mut R,
) -> Observation {
    let placed = Placed { surfels: &model.surfels, rotation: *rotation, translation: *translation };
    let Some(viewport) = render::object_viewport(camera, &placed, 1.0) else {
        return Observation {
            points: Vec::new(),
            handle_visible: (model.category == Category::Mug).then_some(false),
            visible_pixels: 0,
        };
    };
    let rendered = render::render(camera, viewport, None, &[placed], 1.0, MAX_RANGE_M);
    let depth = sensor.apply(&rendered, rng);
    let w = viewport.width as usize;
    let mut points = Vec::new();
    let mut visible = 0;
    for (i, (&l, &z)) in rendered.label.iter().zip(&depth).enumerate() {
        if l == render::LABEL_NONE {
            continue;
        }
        visible += 1;
        if z.is_finite() {
            points.push(back_project(camera, viewport.x0 as usize + i % w, viewport.y0 as usize + i / w, z));
        }
    }
    Observation {
        points: subsample(points, max_points, rng),
        handle_visible: handle_visibility(model, &rendered, 0),
        visible_pixels: visible,
    }
}
