//! The REAL275 object models: `instances.json` plus one PLY point set per instance.
//!
//! Conventions, checked against the shipped files: each PLY holds 1024 surface points
//! in the NOCS canonical frame (y up = symmetry axis, a mug's handle towards +x),
//! normalized so that the diagonal of the box `2·max|p|` per axis is 1; multiplying by
//! the instance's `diagonal_m` gives metres, and `size_m` is then `2·max|p|` per axis
//! (the box is centred on the origin, which for mugs is the body's axis, not the
//! handle-inclusive bounding-box centre).

use crate::geometry::ply::{self, PlyError};
use crate::geometry::Category;
use crate::synth::surface::Surfels;
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// `instances.json` larger than this is refused (the real one is ~6 kB).
pub const MAX_INDEX_BYTES: u64 = 1 << 20;
/// A model with fewer points cannot be splatted into a closed surface.
pub const MIN_MODEL_POINTS: usize = 100;
/// More points than this cannot be told apart in a render's pixel labels.
pub const MAX_MODEL_POINTS: usize = 1 << 16;
/// A mug point belongs to the handle when its x exceeds the body radius (max |z|)
/// by this fraction of that radius.
pub const HANDLE_MARGIN: f32 = 0.08;
/// A laptop's base: the points this close to its bottom (fraction of the box diagonal).
pub const LAPTOP_BASE_THICKNESS: f32 = 0.04;
/// The largest lid turn [`ObjectModel::with_lid_turned`] accepts (degrees).
pub const MAX_LID_TURN_DEG: f64 = 40.0;

/// The smallest per-axis factor [`ObjectModel::with_scale`] accepts.
pub const MIN_INSTANCE_SCALE: f64 = 0.5;

/// The largest per-axis factor [`ObjectModel::with_scale`] accepts.
pub const MAX_INSTANCE_SCALE: f64 = 2.0;

/// Which instances a scene draws from: the 18 REAL275 train or the 18 test instances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Instances the network may be trained on.
    Train,
    /// Instances only ever used for measuring.
    Test,
}

impl Split {
    /// The lowercase name used in `instances.json` and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Split {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "train" => Ok(Split::Train),
            "test" => Ok(Split::Test),
            other => Err(format!("unknown split {other:?} (expected train or test)")),
        }
    }
}

/// Why the model library could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// `instances.json` could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// `instances.json` is not the expected JSON.
    #[error("{path}: {reason}")]
    Index {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An instance's PLY could not be read.
    #[error("model of {instance}: {source}")]
    Ply {
        /// The instance.
        instance: String,
        /// What went wrong.
        source: PlyError,
    },
    /// An instance's points or metadata are unusable.
    #[error("model of {instance}: {reason}")]
    Invalid {
        /// The instance.
        instance: String,
        /// What is wrong.
        reason: String,
    },
}

#[derive(serde::Deserialize)]
struct IndexEntry {
    category: String,
    diagonal_m: f64,
    file: String,
    size_m: [f64; 3],
    split: String,
}

/// One object instance at metric scale, prepared for splatting.
#[derive(Debug, Clone)]
pub struct ObjectModel {
    /// The instance name (the key in `instances.json`).
    pub name: String,
    /// Its category.
    pub category: Category,
    /// Its split.
    pub split: Split,
    /// The tight box extent (metres), the ground-truth size.
    pub size: Vector3<f64>,
    /// The surface points in the object frame (metres), prepared for splatting.
    pub surfels: Surfels,
    /// For mugs, which points belong to the handle (empty for other categories).
    pub handle: Vec<bool>,
}

impl ObjectModel {
    /// Builds a model from normalized points (unit box diagonal) and its metadata.
    pub fn from_normalized(
        name: &str,
        category: Category,
        split: Split,
        diagonal_m: f64,
        size_m: Vector3<f64>,
        normalized: &[Vector3<f32>],
    ) -> Result<ObjectModel, ModelError> {
        let invalid = |reason: String| ModelError::Invalid { instance: name.to_string(), reason };
        if !(diagonal_m.is_finite() && diagonal_m > 0.0 && diagonal_m < 10.0) {
            return Err(invalid(format!("diagonal_m {diagonal_m} is not a positive length below 10 m")));
        }
        if !size_m.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(invalid(format!("size_m {:?} is not positive", size_m.as_slice())));
        }
        if !(MIN_MODEL_POINTS..=MAX_MODEL_POINTS).contains(&normalized.len()) {
            return Err(invalid(format!(
                "{} points (between {MIN_MODEL_POINTS} and {MAX_MODEL_POINTS} needed)",
                normalized.len()
            )));
        }
        if let Some(i) = normalized.iter().position(|p| !p.iter().all(|c| c.is_finite() && c.abs() <= 1.0)) {
            return Err(invalid(format!("point {i} is not finite or outside the unit box")));
        }
        let scale = diagonal_m as f32;
        let points: Vec<Vector3<f32>> = normalized.iter().map(|p| p * scale).collect();
        let handle = if category == Category::Mug {
            let radius = points.iter().map(|p| p.z.abs()).fold(0.0f32, f32::max);
            points.iter().map(|p| p.x > radius * (1.0 + HANDLE_MARGIN)).collect()
        } else {
            Vec::new()
        };
        Ok(ObjectModel {
            name: name.to_string(),
            category,
            split,
            size: size_m,
            surfels: Surfels::from_points(points),
            handle,
        })
    }

    /// This laptop with its lid turned about the hinge by `degrees` (positive opens it
    /// further), re-centred on the new tight box, whose extent becomes the size: another
    /// instance of the category, since REAL275 has only three train laptops and their lids
    /// stand at 118–133° where the test laptops' stand at 123–138°.
    ///
    /// In the NOCS frame a laptop's base lies flat at the bottom (lowest y), reaching from
    /// the hinge towards +x; the lid rises from the hinge towards −x. The base is the
    /// points within [`LAPTOP_BASE_THICKNESS`] (of the box diagonal) of the bottom and not
    /// behind the hinge; the hinge is the base's smallest x, at the bottom.
    pub fn with_lid_turned(&self, degrees: f64) -> Result<ObjectModel, ModelError> {
        let invalid = |reason: String| ModelError::Invalid { instance: self.name.clone(), reason };
        if self.category != Category::Laptop {
            return Err(invalid(format!("only a laptop has a lid to turn, not a {}", self.category)));
        }
        if !(degrees.is_finite() && degrees.abs() <= MAX_LID_TURN_DEG) {
            return Err(invalid(format!("a lid turn of {degrees}° is not within ±{MAX_LID_TURN_DEG}°")));
        }
        let points = &self.surfels.points;
        let diagonal = self.size.norm() as f32;
        let bottom = self.bottom_y();
        let band = bottom + LAPTOP_BASE_THICKNESS * diagonal;
        let hinge_x = points.iter().filter(|p| p.y <= band).map(|p| p.x).fold(f32::INFINITY, f32::min);
        let lid = |p: &Vector3<f32>| p.y > band || p.x < hinge_x;
        let lid_points = points.iter().filter(|p| lid(p)).count();
        if lid_points * 10 < points.len() || lid_points * 10 > points.len() * 9 {
            return Err(invalid(format!("{lid_points} of {} points above the base: no lid to turn", points.len())));
        }
        let (sin, cos) = (degrees.to_radians() as f32).sin_cos();
        let turned: Vec<Vector3<f32>> = points
            .iter()
            .map(|p| {
                if !lid(p) {
                    return *p;
                }
                // A rotation about the hinge line (parallel to z): the lid's direction
                // from the hinge, at angle θ from +x, goes to θ + degrees.
                let (dx, dy) = (p.x - hinge_x, p.y - bottom);
                Vector3::new(hinge_x + cos * dx - sin * dy, bottom + sin * dx + cos * dy, p.z)
            })
            .collect();
        let extent = |ps: &[Vector3<f32>]| {
            let lo = ps.iter().fold(Vector3::repeat(f32::INFINITY), |a, p| a.inf(p));
            let hi = ps.iter().fold(Vector3::repeat(f32::NEG_INFINITY), |a, p| a.sup(p));
            (lo, hi)
        };
        let (lo0, hi0) = extent(points);
        let (lo, hi) = extent(&turned);
        let centre = (lo + hi) / 2.0;
        // The surface samples fall a little short of the mesh's box; keep that ratio, so
        // an unturned lid gives back the instance's own size.
        let size = Vector3::from_fn(|i, _| self.size[i] * ((hi[i] - lo[i]) / (hi0[i] - lo0[i]).max(1e-6)) as f64);
        if turned.iter().any(|p| (p - centre).iter().any(|c| !c.is_finite())) || size.iter().any(|s| !(*s > 0.0)) {
            return Err(invalid(format!("turning the lid by {degrees}° gave a degenerate box")));
        }
        Ok(ObjectModel {
            name: format!("{}_lid{:+}", self.name, degrees),
            category: self.category,
            split: self.split,
            size,
            surfels: Surfels::from_points(turned.iter().map(|p| p - centre).collect()),
            handle: Vec::new(),
        })
    }

    /// This instance stretched by `scale` per object axis: another instance of the
    /// category, of a size the split's own instances do not have. REAL275's test
    /// instances lie outside the train instances' size range (a camera with an 18 cm
    /// lens against train cameras of 4–14 cm; taller cans, shorter and wider bottles), and
    /// a refiner calibrated only on the train sizes never sees what it does to such an
    /// object (docs/training.md, "Session 26"). A body of revolution (and a mug's body)
    /// is stretched equally along x and z, so it stays one: `scale.z` is then ignored.
    pub fn with_scale(&self, scale: Vector3<f64>) -> Result<ObjectModel, ModelError> {
        let invalid = |reason: String| ModelError::Invalid { instance: self.name.clone(), reason };
        if let Some(s) = scale.iter().find(|s| !(s.is_finite() && (MIN_INSTANCE_SCALE..=MAX_INSTANCE_SCALE).contains(*s))) {
            return Err(invalid(format!("an instance scale of {s} is not within {MIN_INSTANCE_SCALE}..={MAX_INSTANCE_SCALE}")));
        }
        let round = matches!(self.category, Category::Bottle | Category::Bowl | Category::Can | Category::Mug);
        let scale = if round { Vector3::new(scale.x, scale.y, scale.x) } else { scale };
        let f = scale.cast::<f32>();
        Ok(ObjectModel {
            name: format!("{}_x{:.2}y{:.2}z{:.2}", self.name, scale.x, scale.y, scale.z),
            category: self.category,
            split: self.split,
            size: self.size.component_mul(&scale),
            surfels: Surfels::from_points(self.surfels.points.iter().map(|p| p.component_mul(&f)).collect()),
            handle: self.handle.clone(),
        })
    }

    /// The lowest point's y (metres): resting upright, the origin is this far above
    /// the table.
    pub fn bottom_y(&self) -> f32 {
        self.surfels.points.iter().map(|p| p.y).fold(f32::INFINITY, f32::min)
    }

    /// The largest distance of a point from the y axis (metres): the footprint radius.
    pub fn footprint_radius(&self) -> f32 {
        self.surfels.points.iter().map(|p| (p.x * p.x + p.z * p.z).sqrt()).fold(0.0, f32::max)
    }
}

/// All instances of `instances.json`, loaded and prepared.
#[derive(Debug, Clone)]
pub struct ModelLibrary {
    models: Vec<ObjectModel>,
}

impl ModelLibrary {
    /// The models directory beside this crate's source tree (`../shared/data/nocs_models`),
    /// where CI and the development machines keep it.
    pub fn default_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/nocs_models")
    }

    /// Loads `<dir>/instances.json` and every PLY it names (paths relative to `dir`).
    pub fn load(dir: &Path) -> Result<ModelLibrary, ModelError> {
        let path = dir.join("instances.json");
        let io = |source| ModelError::Io { path: path.clone(), source };
        let bytes = std::fs::metadata(&path).map_err(io)?.len();
        if bytes > MAX_INDEX_BYTES {
            return Err(ModelError::Index {
                path: path.clone(),
                reason: format!("{bytes} bytes; an instance index is at most {MAX_INDEX_BYTES}"),
            });
        }
        let text = std::fs::read_to_string(&path).map_err(io)?;
        let index: BTreeMap<String, IndexEntry> =
            serde_json::from_str(&text).map_err(|e| ModelError::Index { path: path.clone(), reason: e.to_string() })?;
        let mut models = Vec::with_capacity(index.len());
        for (name, entry) in index {
            let invalid = |reason: String| ModelError::Invalid { instance: name.clone(), reason };
            let category: Category = entry.category.parse().map_err(|e| invalid(format!("{e}")))?;
            let split: Split = entry.split.parse().map_err(invalid)?;
            let vertices = ply::read_vertices(&dir.join(&entry.file))
                .map_err(|source| ModelError::Ply { instance: name.clone(), source })?;
            let normalized: Vec<Vector3<f32>> = vertices.iter().map(|v| v.coords.cast::<f32>()).collect();
            models.push(ObjectModel::from_normalized(
                &name,
                category,
                split,
                entry.diagonal_m,
                Vector3::from(entry.size_m),
                &normalized,
            )?);
        }
        Ok(ModelLibrary { models })
    }

    /// Every model, sorted by instance name.
    pub fn models(&self) -> &[ObjectModel] {
        &self.models
    }

    /// The models of one split, sorted by instance name.
    pub fn split(&self, split: Split) -> Vec<&ObjectModel> {
        self.models.iter().filter(|m| m.split == split).collect()
    }

    /// The model of an instance, by name.
    pub fn get(&self, name: &str) -> Option<&ObjectModel> {
        self.models.iter().find(|m| m.name == name)
    }

    /// The mean metric size of each category's models in `split`, in class-id order
    /// (what a detector trained on that split regresses sizes towards); `None` when a
    /// category has no model there.
    pub fn mean_sizes(&self, split: Split) -> Option<Vec<[f64; 3]>> {
        Category::ALL
            .iter()
            .map(|&c| {
                let sizes: Vec<Vector3<f64>> = self.split(split).iter().filter(|m| m.category == c).map(|m| m.size).collect();
                (!sizes.is_empty()).then(|| (sizes.iter().sum::<Vector3<f64>>() / sizes.len() as f64).into())
            })
            .collect()
    }
}
