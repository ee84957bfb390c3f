//! Category priors (mean shapes) loaded from PLY files.
//!
//! `Priors` maps each `Category` to its prior points (unit box per axis);
//! `Priors::load_dir("config/priors")` loads `<category>.ply` for all six and
//! `Priors::set(category, path)` replaces one, refusing a bad file with a reason and
//! keeping the old prior. The refiner feeds the first `num_points` of them, in file
//! order, as the release does.

use crate::geometry::ply::{self, PlyError};
use crate::geometry::Category;
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A prior coordinate beyond this magnitude means the file is not normalized to a unit
/// box (e.g. a model in millimetres); such a prior would silently distort every size.
pub const MAX_ABS_COORDINATE: f32 = 1.0;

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

/// The prior point set of each category, in the unit box, as read from file.
#[derive(Debug, Clone, Default)]
pub struct Priors {
    points: BTreeMap<Category, Vec<Vector3<f32>>>,
}

impl Priors {
    /// No priors at all; detections of any category then fail as `UnknownClass`.
    pub fn empty() -> Priors {
        Priors::default()
    }

    /// Loads `<dir>/<category>.ply` for all six categories; any bad file is an error.
    pub fn load_dir(dir: &Path) -> Result<Priors, PriorError> {
        let mut priors = Priors::empty();
        for category in Category::ALL {
            priors.set(category, &dir.join(format!("{}.ply", category.name())))?;
        }
        Ok(priors)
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
}
