//! Step gains: how much of each step's proposed update the refiner applies, per category
//! and step.
//!
//! The network is memoryless: step k sees the same observed points as step 1, only
//! focalized at another estimate. Where its update reads little more than where the
//! points lie (the laptop's translation head trusts the observed centroid by about a
//! quarter, the share that is right for one step: docs/training.md, "Session 15"),
//! applying that update again at every step reuses the same evidence as if it were new,
//! and the estimate walks to what the points alone say, away from the detector's
//! information. A gain `g` applies the fraction `g` of a step's update: the translation
//! and size moved by `g` of their proposed change, the rotation turned by `g` of the
//! proposed rotation's angle about the same axis. Gains of 1 are the paper's loop.
//!
//! Gains are fitted on validation bags of training instances (`georef calibrate`,
//! [`crate::calibrate`]) and shipped as `<stem>.steps.json` beside the weights; without
//! that file every gain is 1.

use super::extent::Extent;
use crate::geometry::Category;
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The most steps a gains file may list per category (runs longer than the list reuse
/// its last entry).
pub const MAX_STEPS: usize = 64;

/// The largest gain accepted: a gain above 1 extrapolates the network's update, which a
/// fit may choose where the network under-corrects, but never by more than this.
pub const MAX_GAIN: f64 = 2.0;

/// The fractions of one step's update that are applied.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gain {
    /// Of the translation change.
    pub translation: f64,
    /// Of the rotation update's angle (about its own axis).
    pub rotation: f64,
    /// Of the size change.
    pub size: f64,
}

impl Gain {
    /// The whole update (the paper's loop).
    pub const ONE: Gain = Gain { translation: 1.0, rotation: 1.0, size: 1.0 };

    /// Applies this gain to a step from `(rotation, translation, size)` whose full update
    /// is `delta` (left-multiplied), `next_translation` and `next_size`.
    pub fn apply(
        &self,
        rotation: &Matrix3<f64>,
        translation: &Vector3<f64>,
        size: &Vector3<f64>,
        delta: &Matrix3<f64>,
        next_translation: &Vector3<f64>,
        next_size: &Vector3<f64>,
    ) -> (Matrix3<f64>, Vector3<f64>, Vector3<f64>) {
        if *self == Gain::ONE {
            // Bit-identical to the paper's update (the parity fixture checks this path).
            return (delta * rotation, *next_translation, *next_size);
        }
        let turn = Rotation3::from_matrix_unchecked(*delta);
        // `powf` scales the angle about the same axis; for a half turn (axis undefined
        // up to sign) it still returns a rotation, and the fit never yields such steps.
        let partial = turn.powf(self.rotation).into_inner();
        (
            partial * rotation,
            translation + (next_translation - translation) * self.translation,
            size + (next_size - size) * self.size,
        )
    }

    fn check(&self) -> Result<(), String> {
        for (name, g) in [("translation", self.translation), ("rotation", self.rotation), ("size", self.size)] {
            if !(g.is_finite() && (0.0..=MAX_GAIN).contains(&g)) {
                return Err(format!("{name} gain {g} is not within 0..={MAX_GAIN}"));
            }
        }
        Ok(())
    }
}

/// Per-category step gains; a category without an entry gets [`Gain::ONE`] at every step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepGains {
    /// What the gains were fitted on (bags, model, command): kept with the file so that a
    /// shipped gains file says where it came from.
    #[serde(default)]
    pub fitted_on: String,
    /// `gains[category][k]` applies to step k + 1; later steps reuse the last entry.
    pub gains: BTreeMap<Category, Vec<Gain>>,
    /// The share of the final alignment's turn ([`super::align`]) a category applies after
    /// the last step; a category without an entry is not aligned.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub align: BTreeMap<Category, f64>,
    /// The categories whose alignment also fits each of the category's instance shapes
    /// ([`crate::priors::InstanceShape`]), each with the margin by which the best shape's
    /// cost must undercut the prior's to be used ([`super::align::chosen_fit`]); the
    /// others fit the prior alone.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub align_shapes: BTreeMap<Category, f64>,
    /// The share of the fitted centre's shift ([`super::align::Alignment::translation`])
    /// an aligned category applies to the network's translation; without an entry the
    /// network's translation is kept.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub align_centre: BTreeMap<Category, f64>,
    /// The aligned categories whose prior fit also searches the object's turn about its y
    /// axis ([`super::align::twist_alternative`]), each with the margin by which the
    /// search's cost must undercut the plain fit's to be used
    /// ([`super::align::chosen_fit`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub align_twist: BTreeMap<Category, f64>,
    /// The categories whose box is grown after the last step to hold the observed points
    /// ([`super::extent`]), with the settings; the others keep the box they have.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub extent: BTreeMap<Category, Extent>,
}

/// Why a gains file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum GainsError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a gains file.
    #[error("parsing {path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse error.
        source: serde_json::Error,
    },
    /// A value is out of range.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

impl StepGains {
    /// Gains of 1 everywhere: the paper's loop.
    pub fn paper() -> StepGains {
        StepGains::default()
    }

    /// The gain of `category` at step `step` (1-based).
    pub fn at(&self, category: Category, step: usize) -> Gain {
        match self.gains.get(&category) {
            Some(list) if !list.is_empty() => list[step.saturating_sub(1).min(list.len() - 1)],
            _ => Gain::ONE,
        }
    }

    /// The share of the final alignment's turn `category` applies (0: not aligned).
    pub fn align(&self, category: Category) -> f64 {
        self.align.get(&category).copied().unwrap_or(0.0)
    }

    /// The share of the fitted centre's shift an aligned `category` applies (0: none).
    pub fn align_centre(&self, category: Category) -> f64 {
        self.align_centre.get(&category).copied().unwrap_or(0.0)
    }

    /// Whether every gain is 1, nothing is aligned and no box is grown: the paper's loop.
    pub fn is_paper(&self) -> bool {
        self.gains.values().flatten().all(|g| *g == Gain::ONE) && self.align.values().all(|a| *a == 0.0) && self.extent.is_empty()
    }

    /// The gains file that belongs to a weights file: `<stem>.steps.json` beside it.
    pub fn path_beside(weights: &Path) -> PathBuf {
        weights.with_extension("steps.json")
    }

    /// Reads `<stem>.steps.json` beside a weights file; gains of 1 when there is none.
    pub fn load_beside(weights: &Path) -> Result<StepGains, GainsError> {
        let path = Self::path_beside(weights);
        if path.exists() {
            Self::load(&path)
        } else {
            Ok(StepGains::paper())
        }
    }

    /// Reads and checks a gains file.
    pub fn load(path: &Path) -> Result<StepGains, GainsError> {
        let text = std::fs::read_to_string(path).map_err(|source| GainsError::Io { path: path.to_path_buf(), source })?;
        let gains: StepGains =
            serde_json::from_str(&text).map_err(|source| GainsError::Json { path: path.to_path_buf(), source })?;
        gains.validate().map_err(|reason| GainsError::Invalid { path: path.to_path_buf(), reason })?;
        Ok(gains)
    }

    /// Checks every gain is in range and no list is longer than [`MAX_STEPS`].
    pub fn validate(&self) -> Result<(), String> {
        for (category, list) in &self.gains {
            if list.len() > MAX_STEPS {
                return Err(format!("{category}: {} steps listed, at most {MAX_STEPS}", list.len()));
            }
            for (k, g) in list.iter().enumerate() {
                g.check().map_err(|e| format!("{category}, step {}: {e}", k + 1))?;
            }
        }
        for (category, a) in &self.align {
            if !(a.is_finite() && (0.0..=1.0).contains(a)) {
                return Err(format!("{category}: alignment gain {a} is not within 0..=1"));
            }
        }
        for (category, a) in &self.align_centre {
            if !(a.is_finite() && (0.0..=1.0).contains(a)) {
                return Err(format!("{category}: alignment centre share {a} is not within 0..=1"));
            }
            // The centre comes from the fit the turn runs: without a turn it would be ignored.
            if *a > 0.0 && self.align(*category) == 0.0 {
                return Err(format!("{category}: alignment centre share {a} without an alignment share (\"align\")"));
            }
        }
        for (category, m) in &self.align_twist {
            if !(m.is_finite() && (0.0..=1.0).contains(m)) {
                return Err(format!("{category}: twist margin {m} is not within 0..=1"));
            }
            if self.align(*category) == 0.0 {
                return Err(format!("{category}: twist margin {m} without an alignment share (\"align\")"));
            }
        }
        for (category, e) in &self.extent {
            e.check().map_err(|reason| format!("{category}: {reason}"))?;
        }
        Ok(())
    }

    /// Writes the gains as pretty JSON (atomically: a reader sees the old file or the new).
    pub fn save(&self, path: &Path) -> Result<(), crate::atomic::OutputError> {
        let text = serde_json::to_string_pretty(self).expect("gains always serialize");
        crate::atomic::write(path, text + "\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn turn(deg: f64) -> Matrix3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), deg.to_radians()).into_inner()
    }

    #[test]
    fn a_gain_applies_that_share_of_each_update() {
        let g = Gain { translation: 0.25, rotation: 0.5, size: 0.0 };
        let (r, t, s) = g.apply(
            &Matrix3::identity(),
            &Vector3::new(0.0, 0.0, 1.0),
            &Vector3::new(0.1, 0.1, 0.1),
            &turn(20.0),
            &Vector3::new(0.04, 0.0, 1.0),
            &Vector3::new(0.2, 0.1, 0.1),
        );
        assert!((r - turn(10.0)).norm() < 1e-12);
        assert!((t - Vector3::new(0.01, 0.0, 1.0)).norm() < 1e-12);
        assert_eq!(s, Vector3::new(0.1, 0.1, 0.1));
    }

    #[test]
    fn gain_one_is_the_plain_update_and_missing_categories_get_it() {
        let (r0, t0, s0) = (turn(3.0), Vector3::new(0.1, 0.2, 0.9), Vector3::new(0.1, 0.2, 0.3));
        let (d, t1, s1) = (turn(7.0), Vector3::new(0.11, 0.19, 0.95), Vector3::new(0.12, 0.2, 0.3));
        assert_eq!(Gain::ONE.apply(&r0, &t0, &s0, &d, &t1, &s1), (d * r0, t1, s1));
        let mut gains = StepGains::paper();
        assert!(gains.is_paper());
        gains.gains.insert(Category::Laptop, vec![Gain::ONE, Gain { translation: 0.1, ..Gain::ONE }]);
        assert_eq!(gains.at(Category::Mug, 3), Gain::ONE);
        assert_eq!(gains.at(Category::Laptop, 1), Gain::ONE);
        assert_eq!(gains.at(Category::Laptop, 2).translation, 0.1);
        assert_eq!(gains.at(Category::Laptop, 9).translation, 0.1, "later steps reuse the last entry");
        assert!(!gains.is_paper());
    }

    #[test]
    fn files_round_trip_and_bad_values_are_refused_with_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("m.safetensors");
        assert_eq!(StepGains::load_beside(&weights).unwrap(), StepGains::paper(), "no file: the paper's loop");
        let mut gains = StepGains { fitted_on: "test".into(), ..StepGains::paper() };
        gains.gains.insert(Category::Camera, vec![Gain { translation: 0.5, rotation: 0.0, size: 1.0 }]);
        gains.align.insert(Category::Mug, 0.75);
        gains.align_centre.insert(Category::Mug, 0.5);
        gains.align_twist.insert(Category::Mug, 0.005);
        gains.extent.insert(Category::Camera, Extent { quantile: 0.02, gate: 1.3 });
        assert!(!gains.is_paper());
        gains.save(&StepGains::path_beside(&weights)).unwrap();
        assert_eq!(StepGains::load_beside(&weights).unwrap(), gains);

        let bad = dir.path().join("bad.steps.json");
        for (text, want) in [
            (r#"{"gains": {"camera": [{"translation": -0.1, "rotation": 1, "size": 1}]}}"#, "translation gain -0.1"),
            (r#"{"gains": {"camera": [{"translation": 1, "rotation": 2.5, "size": 1}]}}"#, "rotation gain 2.5"),
            (r#"{"gains": {"teapot": []}}"#, "parsing"),
            (r#"{"gains": {}, "extra": 1}"#, "parsing"),
            (r#"{"gains": {}, "align": {"mug": 1.5}}"#, "alignment gain 1.5"),
            (r#"{"gains": {}, "align_centre": {"laptop": -0.2}}"#, "centre share -0.2"),
            (r#"{"gains": {}, "align_centre": {"laptop": 0.5}}"#, "without an alignment share"),
            (r#"{"gains": {}, "align": {"mug": 0.9}, "align_twist": {"mug": -0.01}}"#, "twist margin -0.01"),
            (r#"{"gains": {}, "align_twist": {"mug": 0.01}}"#, "twist margin 0.01 without an alignment share"),
            (r#"{"gains": {}, "extent": {"camera": {"quantile": 0.5, "gate": 1.3}}}"#, "camera: extent quantile 0.5"),
            (r#"{"gains": {}, "extent": {"camera": {"quantile": 0.02}}}"#, "parsing"),
        ] {
            std::fs::write(&bad, text).unwrap();
            let err = StepGains::load(&bad).unwrap_err().to_string();
            assert!(err.contains(want) && err.contains("bad.steps.json"), "{err}");
        }
    }
}
