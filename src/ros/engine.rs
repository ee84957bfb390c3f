//! The refiner the worker runs, and how parameter changes replace its parts.
//!
//! The worker takes a read lock per frame; a parameter change takes the write lock
//! (on a blocking thread, between two frames), so a frame is always refined with one
//! consistent model and prior set.

use crate::geometry::Category;
use crate::priors::Priors;
use crate::refine::gains::StepGains;
use crate::refine::{load_network, GeoRefRefiner};
use crate::ros::param_server::ParamEffects;
use crate::ros::params::Settings;
use candle_core::Device;
use ros2_client::ParameterValue;
use std::path::Path;
use std::sync::{Arc, RwLock};

/// The shared, replaceable refiner.
pub type SharedRefiner = Arc<RwLock<GeoRefRefiner>>;


/// Loads every prior of `settings`; any bad file is an error naming it.
pub fn load_priors(settings: &Settings) -> Result<Priors, String> {
    let mut priors = Priors::empty();
    for (category, path) in &settings.priors {
        priors.set(*category, path).map_err(|e| e.to_string())?;
    }
    priors.load_shapes(&settings.shapes_dir).map_err(|e| e.to_string())?;
    Ok(priors)
}

/// The step gains `settings` ask for: those beside the weights, or gains of 1.
fn chosen_gains(settings: &Settings, beside: StepGains) -> StepGains {
    if settings.step_gains {
        beside
    } else {
        StepGains::paper()
    }
}

/// Builds the refiner of `settings` (CPU).
pub fn build(settings: &Settings) -> Result<GeoRefRefiner, String> {
    let (model, gains) = load_network(&settings.model_path, &Device::Cpu)?;
    Ok(GeoRefRefiner::new(model, load_priors(settings)?, Device::Cpu).with_step_gains(chosen_gains(settings, gains)))
}

/// Applies model and prior parameters to the shared refiner.
pub struct EngineEffects {
    /// The refiner the worker uses.
    pub refiner: SharedRefiner,
}

impl ParamEffects for EngineEffects {
    fn apply(&self, name: &str, value: &ParameterValue, next: &Settings) -> Result<(), String> {
        if name == "step_gains" {
            let beside = StepGains::load_beside(&next.model_path)
                .map_err(|e| format!("step gains for {}: {e}", next.model_path.display()))?;
            let mut r = self.refiner.write().unwrap_or_else(|e| e.into_inner());
            r.set_step_gains(chosen_gains(next, beside));
            return Ok(());
        }
        let ParameterValue::String(path) = value else {
            return Ok(()); // numeric parameters are read from the settings per frame
        };
        if let Some(cat) = name.strip_prefix("priors.") {
            let category: Category = cat.parse().map_err(|e| format!("{e}"))?;
            // Load outside the write lock so the worker is not held up by file I/O.
            let (mut trial, needed) = {
                let r = self.refiner.read().unwrap_or_else(|e| e.into_inner());
                (r.priors().clone(), r.num_points())
            };
            trial.set(category, Path::new(path)).map_err(|e| e.to_string())?;
            let have = trial.get(category).map_or(0, |p| p.len());
            if have < needed {
                return Err(format!("{path} has {have} points; the network needs at least {needed}"));
            }
            self.refiner
                .read()
                .unwrap_or_else(|e| e.into_inner())
                .set_prior(category, Path::new(path))
                .map_err(|e| e.to_string())?;
            return Ok(());
        }
        if name == "shapes_dir" {
            self.refiner
                .read()
                .unwrap_or_else(|e| e.into_inner())
                .set_shapes(Path::new(path))
                .map_err(|e| e.to_string())?;
            return Ok(());
        }
        if name == "model_path" {
            let (model, gains) = load_network(Path::new(path), &Device::Cpu)?;
            let mut r = self.refiner.write().unwrap_or_else(|e| e.into_inner());
            let current = r.num_points();
            if model.config().num_points() != current {
                return Err(format!(
                    "{} takes {} points but the running network takes {current}; restart the node to change num_points",
                    path,
                    model.config().num_points()
                ));
            }
            let priors = r.priors();
            *r = GeoRefRefiner::new(model, priors, Device::Cpu).with_step_gains(chosen_gains(next, gains));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::params::ParamTable;

    #[test]
    fn the_step_gains_parameter_switches_between_the_shipped_gains_and_the_papers_loop() {
        let mut table = ParamTable::new();
        let shipped = StepGains::load_beside(&table.settings().model_path).unwrap();
        assert!(!shipped.is_paper(), "the shipped model comes with fitted step gains");
        let effects = EngineEffects { refiner: Arc::new(RwLock::new(build(&table.settings()).unwrap())) };
        let gains = || effects.refiner.read().unwrap().step_gains().clone();
        assert_eq!(gains(), shipped);

        for (on, want) in [(false, StepGains::paper()), (true, shipped.clone())] {
            table.set("step_gains", ParameterValue::Boolean(on)).unwrap();
            effects.apply("step_gains", &ParameterValue::Boolean(on), &table.settings()).unwrap();
            assert_eq!(gains(), want, "step_gains = {on}");
        }
        // A model reloaded while the gains are off stays on the paper's loop.
        table.set("step_gains", ParameterValue::Boolean(false)).unwrap();
        let path = ParameterValue::String(crate::ros::params::DEFAULT_MODEL.into());
        effects.apply("model_path", &path, &table.settings()).unwrap();
        assert!(gains().is_paper());
    }

    #[test]
    fn the_shapes_dir_parameter_reloads_the_instance_shapes_or_keeps_them() {
        let table = ParamTable::new();
        let effects = EngineEffects { refiner: Arc::new(RwLock::new(build(&table.settings()).unwrap())) };
        let cameras = || effects.refiner.read().unwrap().priors().shapes(Category::Camera).len();
        assert_eq!(cameras(), 3, "the node starts with the shipped shapes");
        let empty = tempfile::tempdir().unwrap();
        let set = |dir: &Path| effects.apply("shapes_dir", &ParameterValue::String(dir.display().to_string()), &table.settings());
        let e = set(empty.path()).unwrap_err();
        assert!(e.contains("shapes.json"), "{e}");
        assert_eq!(cameras(), 3, "a directory without an index is refused and the shapes kept");
        std::fs::write(empty.path().join("shapes.json"), "{}").unwrap();
        set(empty.path()).unwrap();
        assert_eq!(cameras(), 0, "an empty index: the alignment fits the priors alone");
    }
}
