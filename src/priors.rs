//! Category priors (mean shapes) loaded from PLY files.
//!
//! `Priors` maps each `Category` to its prior points (unit box per axis);
//! `Priors::load_dir("config/priors")` loads `<category>.ply` for all six and
//! `Priors::set(category, path)` replaces one, refusing a bad file with a reason and
//! keeping the old prior. The refiner feeds the first `num_points` of them, in file
//! order, as the release does.
//!
//! Beside the mean shapes a category can have instance shapes ([`InstanceShape`]): the
//! training instances' own models, which the final alignment may fit besides the mean
//! shape ([`crate::refine::align`]). `load_dir` reads them from `<dir>/shapes/shapes.json`
//! when that index exists; [`Priors::load_shapes`] reads another directory.

use crate::geometry::ply::{self, PlyError};
use crate::geometry::Category;
use nalgebra::Vector3;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A prior coordinate beyond this magnitude means the file is not normalized to a unit
/// box (e.g. a model in millimetres); such a prior would silently distort every size.
pub const MAX_ABS_COORDINATE: f32 = 1.0;

/// An instance-shape index larger than this is not one (a REAL275 index is 3 kB).
pub const MAX_SHAPE_INDEX_BYTES: u64 = 1 << 20;
/// A category has at most this many instance shapes: each is one more fit per detection.
pub const MAX_SHAPES_PER_CATEGORY: usize = 16;
/// Points an instance shape has at least and at most.
pub const SHAPE_POINTS: std::ops::RangeInclusive<usize> = 16..=65_536;
/// An instance shape may exceed the unit box by this much: `size_m` and `diagonal_m` are
/// rounded to the micrometre, which leaves REAL275's mugs up to 0.2 % outside.
const SHAPE_BOX_SLACK: f32 = 5e-3;

/// Why a prior could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum PriorError {
    /// The PLY file could not be read.
    #[error("prior for {category} from {path}: {source}")]
    Ply {
        /// The category the file was meant for.
        category: Category,
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: PlyError,
    },
    /// The file was read but its points are not a usable prior.
    #[error("prior for {category} from {path}: {reason}")]
    Invalid {
        /// The category the file was meant for.
        category: Category,
        /// The file.
        path: PathBuf,
        /// What is wrong with the points.
        reason: String,
    },
}

/// Why a set of instance shapes could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ShapeError {
    /// The index could not be read.
    #[error("instance shapes index {path}: {source}")]
    Io {
        /// The index.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The index is not a valid index.
    #[error("instance shapes index {path}: {reason}")]
    Index {
        /// The index.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// One shape's PLY could not be read.
    #[error("instance shape {name}: {source}")]
    Ply {
        /// The shape's name.
        name: String,
        /// What went wrong.
        source: PlyError,
    },
    /// One shape's entry or points are not usable.
    #[error("instance shape {name}: {reason}")]
    Invalid {
        /// The shape's name.
        name: String,
        /// What is wrong.
        reason: String,
    },
}

/// One entry of `shapes.json`: an entry of REAL275's `instances.json` without its `split`
/// (points normalized to the unit box diagonal, the metric size).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ShapeEntry {
    category: String,
    diagonal_m: f64,
    size_m: [f64; 3],
    file: String,
}

/// A known instance of a category: its model's points in the unit box per axis (as a
/// prior's: the size is about twice the largest |coordinate| on each axis, so a mug's box
/// is centred on its body, not on its handle) and its metric size, by which
/// [`crate::calibrate`] recognises the instance in a bag's ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceShape {
    /// The instance's name.
    pub name: String,
    /// Its size (metres), REAL275's `size_m`.
    pub size_m: Vector3<f64>,
    /// Its surface points, each axis divided by its size.
    pub points: Vec<Vector3<f32>>,
}

/// The prior point set of each category, in the unit box, as read from file, and the
/// categories' instance shapes.
#[derive(Debug, Clone, Default)]
pub struct Priors {
    points: BTreeMap<Category, Vec<Vector3<f32>>>,
    shapes: BTreeMap<Category, Vec<InstanceShape>>,
}

impl Priors {
    /// No priors at all; detections of any category then fail as `UnknownClass`.
    pub fn empty() -> Priors {
        Priors::default()
    }

    /// Loads `<dir>/<category>.ply` for all six categories, and the instance shapes of
    /// `<dir>/shapes/shapes.json` if that exists; any bad file is an error.
    pub fn load_dir(dir: &Path) -> Result<Priors, PriorLoadError> {
        let mut priors = Priors::empty();
        for category in Category::ALL {
            priors.set(category, &dir.join(format!("{}.ply", category.name())))?;
        }
        let shapes = dir.join("shapes");
        if shapes.join(SHAPE_INDEX).is_file() {
            priors.load_shapes(&shapes)?;
        }
        Ok(priors)
    }

    /// Replaces every category's instance shapes with those of `<dir>/shapes.json` (its
    /// files relative to `dir`). On error the previous shapes are kept.
    pub fn load_shapes(&mut self, dir: &Path) -> Result<(), ShapeError> {
        let path = dir.join(SHAPE_INDEX);
        let io = |source| ShapeError::Io { path: path.clone(), source };
        let bytes = std::fs::metadata(&path).map_err(io)?.len();
        let bad_index = |reason: String| ShapeError::Index { path: path.clone(), reason };
        if bytes > MAX_SHAPE_INDEX_BYTES {
            return Err(bad_index(format!("{bytes} bytes; an index is at most {MAX_SHAPE_INDEX_BYTES}")));
        }
        let text = std::fs::read_to_string(&path).map_err(io)?;
        let index: BTreeMap<String, ShapeEntry> = serde_json::from_str(&text).map_err(|e| bad_index(e.to_string()))?;
        let mut shapes: BTreeMap<Category, Vec<InstanceShape>> = BTreeMap::new();
        for (name, entry) in index {
            let invalid = |reason: String| ShapeError::Invalid { name: name.clone(), reason };
            let category: Category = entry.category.parse().map_err(|e| invalid(format!("{e}")))?;
            let size = Vector3::from(entry.size_m);
            if !size.iter().all(|s| s.is_finite() && *s > 1e-4 && *s < 10.0) {
                return Err(invalid(format!("size_m {:?} is not a size between 0.1 mm and 10 m", entry.size_m)));
            }
            if !(entry.diagonal_m.is_finite() && entry.diagonal_m >= size.amax() && entry.diagonal_m < 20.0) {
                return Err(invalid(format!("diagonal_m {} is not the diagonal of size_m", entry.diagonal_m)));
            }
            let file = Path::new(&entry.file);
            if file.is_absolute() || file.components().any(|c| matches!(c, std::path::Component::ParentDir)) {
                return Err(invalid(format!("file {} is not inside the index's directory", entry.file)));
            }
            let vertices = ply::read_vertices(&dir.join(file)).map_err(|source| ShapeError::Ply { name: name.clone(), source })?;
            if !SHAPE_POINTS.contains(&vertices.len()) {
                return Err(invalid(format!("{} points; between {} and {} needed", vertices.len(), SHAPE_POINTS.start(), SHAPE_POINTS.end())));
            }
            // Diagonal-normalized model points, metres, then each axis over the size.
            let per_axis = size.map(|s| entry.diagonal_m / s).cast::<f32>();
            let mut points = Vec::with_capacity(vertices.len());
            for (i, v) in vertices.iter().enumerate() {
                let p = v.coords.cast::<f32>().component_mul(&per_axis);
                if !p.iter().all(|c| c.is_finite() && c.abs() <= 0.5 + SHAPE_BOX_SLACK) {
                    return Err(invalid(format!("point {i} lies outside the box size_m gives")));
                }
                points.push(p);
            }
            let list = shapes.entry(category).or_default();
            if list.len() == MAX_SHAPES_PER_CATEGORY {
                return Err(invalid(format!("more than {MAX_SHAPES_PER_CATEGORY} shapes of {category}")));
            }
            list.push(InstanceShape { name, size_m: size, points });
        }
        self.shapes = shapes;
        Ok(())
    }

    /// The instance shapes of `category` (none if none were loaded).
    pub fn shapes(&self, category: Category) -> &[InstanceShape] {
        self.shapes.get(&category).map_or(&[], Vec::as_slice)
    }

    /// The priors shipped in `config/priors` of this crate's source tree.
    pub fn shipped_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/priors")
    }

    /// Replaces the prior of `category` with the points of `path`.
    ///
    /// On error the previous prior (if any) is kept.
    pub fn set(&mut self, category: Category, path: &Path) -> Result<(), PriorError> {
        let vertices = ply::read_vertices(path).map_err(|source| PriorError::Ply {
            category,
            path: path.to_path_buf(),
            source,
        })?;
        let invalid = |reason: String| PriorError::Invalid { category, path: path.to_path_buf(), reason };
        if vertices.is_empty() {
            return Err(invalid("the file has no vertices".into()));
        }
        let mut points = Vec::with_capacity(vertices.len());
        for (i, v) in vertices.iter().enumerate() {
            let p = v.coords.cast::<f32>();
            if !p.iter().all(|c| c.is_finite()) {
                return Err(invalid(format!("vertex {i} is not finite ({}, {}, {})", v.x, v.y, v.z)));
            }
            if p.iter().any(|c| c.abs() > MAX_ABS_COORDINATE) {
                return Err(invalid(format!(
                    "vertex {i} = ({}, {}, {}) lies outside the unit box; priors are normalized per axis",
                    v.x, v.y, v.z
                )));
            }
            points.push(p);
        }
        self.points.insert(category, points);
        Ok(())
    }

    /// All points of the category's prior in file order, if one is loaded.
    pub fn get(&self, category: Category) -> Option<&[Vector3<f32>]> {
        self.points.get(&category).map(Vec::as_slice)
    }

    /// The categories that have a prior.
    pub fn categories(&self) -> impl Iterator<Item = Category> + '_ {
        self.points.keys().copied()
    }
}

/// The index file of a directory of instance shapes.
pub const SHAPE_INDEX: &str = "shapes.json";

/// Why [`Priors::load_dir`] failed: a prior or the instance shapes.
#[derive(Debug, thiserror::Error)]
pub enum PriorLoadError {
    /// A category's prior.
    #[error(transparent)]
    Prior(#[from] PriorError),
    /// The instance shapes.
    #[error(transparent)]
    Shapes(#[from] ShapeError),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_priors_load_with_1024_unit_box_points() {
        let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
        for c in Category::ALL {
            let p = priors.get(c).unwrap();
            assert_eq!(p.len(), 1024, "{c}");
            let extent = |axis: usize| {
                let (lo, hi) = p.iter().fold((f32::MAX, f32::MIN), |(lo, hi), v| (lo.min(v[axis]), hi.max(v[axis])));
                hi - lo
            };
            // Inside the unit box, and filling it along the widest axis.
            assert!(p.iter().all(|v| v.amax() <= 0.5 + 1e-4), "{c}");
            let widest = (0..3).map(extent).fold(0.0f32, f32::max);
            assert!(widest > 0.9, "{c}: widest extent {widest}");
        }
    }

    #[test]
    fn shipped_instance_shapes_are_the_train_instances_in_the_unit_box() {
        let priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
        for c in Category::ALL {
            let shapes = priors.shapes(c);
            assert_eq!(shapes.len(), 3, "{c}");
            for s in shapes {
                assert!(s.name.contains(c.name()), "{} is not a {c}", s.name);
                assert!(s.points.len() >= 1000, "{}", s.name);
                // The size is twice the largest |coordinate| on every axis (to 2 %).
                for axis in 0..3 {
                    let reach = s.points.iter().map(|p| p[axis].abs()).fold(0.0f32, f32::max);
                    assert!((reach - 0.5).abs() < 0.01, "{} axis {axis}: reaches {reach}", s.name);
                }
            }
        }
        let mug = &priors.shapes(Category::Mug)[2];
        assert_eq!(mug.name, "mug_white_green");
        assert_eq!(mug.size_m, Vector3::new(0.164378, 0.088348, 0.102778));
    }

    fn write_index(dir: &Path, entry: &str) {
        std::fs::write(dir.join(SHAPE_INDEX), format!("{{\"a_mug\": {entry}}}")).unwrap();
    }

    #[test]
    fn a_bad_shape_index_is_refused_and_the_old_shapes_kept() {
        let mut priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let shipped = Priors::shipped_dir().join("shapes/mug_vignesh.ply");
        std::fs::copy(&shipped, dir.path().join("m.ply")).unwrap();
        let good = r#"{"category": "mug", "diagonal_m": 0.192867, "size_m": [0.140305, 0.102444, 0.08377], "file": "m.ply"}"#;
        let cases = [
            (r#"{"category": "cup", "diagonal_m": 0.2, "size_m": [0.1, 0.1, 0.1], "file": "m.ply"}"#, "cup"),
            (r#"{"category": "mug", "diagonal_m": 0.2, "size_m": [0.1, -1, 0.1], "file": "m.ply"}"#, "size_m"),
            (r#"{"category": "mug", "diagonal_m": 0.2, "size_m": [0.1, 0.1, 0.1], "file": "../m.ply"}"#, "inside"),
            (r#"{"category": "mug", "diagonal_m": 0.2, "size_m": [0.1, 0.1, 0.1], "file": "none.ply"}"#, "none.ply"),
            // Sizes that do not fit the points: they leave the box.
            (r#"{"category": "mug", "diagonal_m": 0.2, "size_m": [0.05, 0.1, 0.1], "file": "m.ply"}"#, "outside"),
            (r#"{"category": "mug", "size_m": [0.1, 0.1, 0.1], "file": "m.ply"}"#, "diagonal_m"),
        ];
        for (entry, says) in cases {
            write_index(dir.path(), entry);
            let e = priors.load_shapes(dir.path()).unwrap_err().to_string();
            assert!(e.contains(says), "{entry}: {e}");
            assert_eq!(priors.shapes(Category::Mug).len(), 3, "the shipped shapes are kept");
        }
        std::fs::write(dir.path().join(SHAPE_INDEX), "not json").unwrap();
        assert!(priors.load_shapes(dir.path()).is_err());
        write_index(dir.path(), good);
        priors.load_shapes(dir.path()).unwrap();
        assert_eq!(priors.shapes(Category::Mug).len(), 1);
        assert!(priors.shapes(Category::Camera).is_empty());
    }
}
