//! The node's ROS 2 parameters: declarations (description, type, range, choices),
//! validation with reasons, and the typed [`Settings`] the tasks read.
//!
//! The table is the single source of truth: the params file, `-p` overrides and the
//! parameter services all go through [`ParamTable::set`], so a value is checked the
//! same way wherever it comes from.

use crate::geometry::Category;
use crate::ros::qos::QosChoice;
use ros2_client::parameters::{raw, NumericRange, ParameterDescriptor, ParameterType};
use ros2_client::ParameterValue;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

/// What the node does with frames when the worker falls behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FramePolicy {
    /// Keep only the newest `queue_depth` frames; older waiting frames are dropped
    /// (each of their detections gets a `dropped` status).
    Latest,
    /// Process every frame; the intake waits (without blocking DDS threads) for room.
    All,
}

impl FramePolicy {
    /// The parameter's spelling.
    pub fn name(self) -> &'static str {
        match self {
            FramePolicy::Latest => "latest",
            FramePolicy::All => "all",
        }
    }
}

/// The typed view of the parameters, read by the intake, the worker and diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Refinement steps per detection.
    pub iterations: usize,
    /// The network's weights (safetensors); its config JSON lies beside it.
    pub model_path: PathBuf,
    /// Whether the step gains beside the weights (`<stem>.steps.json`) apply; without
    /// them every step's whole update is applied (the paper's loop).
    pub step_gains: bool,
    /// One prior PLY per category.
    pub priors: BTreeMap<Category, PathBuf>,
    /// The directory of instance shapes (`shapes.json`) the final alignment may fit.
    pub shapes_dir: PathBuf,
    /// Observed and prior points per detection fed to the network.
    pub num_points: usize,
    /// Most detections refined in one network call.
    pub max_batch: usize,
    /// Frames waiting for the worker.
    pub queue_depth: usize,
    /// Overload behaviour.
    pub frame_policy: FramePolicy,
    /// How long a partial frame waits for its other messages.
    pub pair_timeout: Duration,
    /// QoS of the three input subscriptions.
    pub input_qos: QosChoice,
    /// QoS of the outputs.
    pub output_qos: QosChoice,
    /// Period of `/diagnostics`.
    pub diagnostics_period: Duration,
    /// Seed of the ball sampling (results are reproducible for a given seed).
    pub seed: u64,
    /// Tracking mode: clouds without detection are refined from their id's last pose.
    pub tracking: bool,
    /// When tracks end (tracking mode).
    pub tracker: crate::track::TrackerConfig,
}

/// How a parameter's value is constrained.
#[derive(Debug, Clone)]
enum Kind {
    Integer { min: i64, max: i64 },
    Double { min: f64, max: f64 },
    Choice(&'static [&'static str]),
    Path,
    Bool,
}

/// One declared parameter.
#[derive(Debug, Clone)]
struct Spec {
    name: String,
    description: String,
    kind: Kind,
    /// Needs a restart: the entities it configures are created once.
    read_only: bool,
    default: ParameterValue,
}

/// The declared parameters and their current values.
#[derive(Debug, Clone)]
pub struct ParamTable {
    specs: Vec<Spec>,
    values: BTreeMap<String, ParameterValue>,
}

/// The default weights, as shipped in `config/models/`.
pub const DEFAULT_MODEL: &str = "config/models/georef.safetensors";

fn spec(name: &str, description: &str, kind: Kind, read_only: bool, default: ParameterValue) -> Spec {
    Spec { name: name.to_string(), description: description.to_string(), kind, read_only, default }
}

impl ParamTable {
    /// All parameters at their defaults.
    pub fn new() -> ParamTable {
        use ParameterValue::*;
        let mut specs = vec![
            spec("iterations", "Refinement steps per detection; applies from the next frame.",
                Kind::Integer { min: 1, max: 10 }, false, Integer(4)),
            spec("model_path", "Network weights (safetensors, config JSON beside it); setting it reloads the network.",
                Kind::Path, false, String(DEFAULT_MODEL.into())),
            spec("step_gains", "Apply the step gains shipped beside the weights (<stem>.steps.json, georef calibrate); false: every step's whole update (the paper's loop).",
                Kind::Bool, false, Boolean(true)),
            spec("num_points", "Observed and prior points per detection; fixed by the network's config, checked at start-up.",
                Kind::Integer { min: 16, max: 4096 }, true, Integer(128)),
            spec("max_batch", "Most detections refined in one network call; larger frames are split.",
                Kind::Integer { min: 1, max: 256 }, false, Integer(16)),
            spec("queue_depth", "Paired frames that may wait for the worker.",
                Kind::Integer { min: 1, max: 100 }, false, Integer(2)),
            spec("frame_policy", "latest: drop the oldest waiting frame when the queue is full (counted); all: process every frame.",
                Kind::Choice(&["latest", "all"]), false, String("latest".into())),
            spec("pair_timeout_ms", "How long a frame's camera_info, clouds and detections may wait for each other.",
                Kind::Integer { min: 1, max: 60_000 }, false, Integer(500)),
            spec("input_qos", "QoS of the input subscriptions (sensor_data matches camera drivers; reliable matches rosbag2 play).",
                Kind::Choice(QosChoice::NAMES), true, String("reliable".into())),
            spec("output_qos", "QoS of refined, status and markers.",
                Kind::Choice(QosChoice::NAMES), true, String("reliable".into())),
            spec("diagnostics_period", "Seconds between /diagnostics messages.",
                Kind::Double { min: 0.05, max: 60.0 }, false, Double(1.0)),
            spec("seed", "Seed of the ball sampling of observed points.",
                Kind::Integer { min: 0, max: i64::MAX }, false, Integer(0)),
            spec("tracking", "Refine a cloud without detection from its id's last refined pose (ids must be stable across frames); off ends every track.",
                Kind::Bool, false, Boolean(false)),
            spec("track_max_age_ms", "A track whose last refined pose is older than this (header stamps) is lost.",
                Kind::Integer { min: 1, max: 60_000 }, false, Integer(500)),
            spec("track_min_fit", "A refinement whose fit inlier fraction is under this ends its id's track (TRACK_LOST); 0 keeps every track.",
                Kind::Double { min: 0.0, max: 1.0 }, false, Double(0.25)),
            spec("track_iterations", "Refinement steps of a cloud seeded from its track (1: GeoReF's tracking step).",
                Kind::Integer { min: 1, max: 10 }, false, Integer(1)),
        ];
        for c in Category::ALL {
            specs.push(spec(
                &format!("priors.{}", c.name()),
                &format!("Prior (mean shape) PLY of category {}; setting it reloads that prior, a bad file is refused and the old prior kept.", c.name()),
                Kind::Path,
                false,
                String(format!("config/priors/{}.ply", c.name())),
            ));
        }
        specs.push(spec(
            "shapes_dir",
            "Directory of instance shapes (shapes.json and its PLYs) that the final alignment fits besides the prior, for the categories the step gains name; setting it reloads them, a bad directory is refused and the old shapes kept.",
            Kind::Path,
            false,
            String("config/priors/shapes".into()),
        ));
        let values = specs.iter().map(|s| (s.name.clone(), s.default.clone())).collect();
        ParamTable { specs, values }
    }

    /// The declared names, sorted.
    pub fn names(&self) -> Vec<String> {
        self.values.keys().cloned().collect()
    }

    /// The current value, `None` for an undeclared name.
    pub fn get(&self, name: &str) -> Option<&ParameterValue> {
        self.values.get(name)
    }

    /// Checks one assignment without applying it.
    pub fn check(&self, name: &str, value: &ParameterValue) -> Result<(), String> {
        let spec = self
            .specs
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| format!("parameter '{name}' is not declared"))?;
        let type_name = |v: &ParameterValue| format!("{:?}", v.to_parameter_type());
        let mismatch = || format!("parameter '{name}' is {}, not {}", type_name(&spec.default), type_name(value));
        match (&spec.kind, value) {
            (Kind::Integer { min, max }, ParameterValue::Integer(v)) => {
                if v < min || v > max {
                    return Err(format!("{name} = {v} is outside [{min}, {max}]"));
                }
            }
            (Kind::Double { min, max }, ParameterValue::Double(v)) => {
                if !(v >= min && v <= max) {
                    return Err(format!("{name} = {v} is outside [{min}, {max}]"));
                }
            }
            (Kind::Choice(choices), ParameterValue::String(v)) => {
                if !choices.contains(&v.as_str()) {
                    return Err(format!("{name} = {v:?} is not one of {}", choices.join(", ")));
                }
            }
            (Kind::Path, ParameterValue::String(v)) => {
                if v.trim().is_empty() {
                    return Err(format!("{name} must be a file path"));
                }
            }
            (Kind::Bool, ParameterValue::Boolean(_)) => {}
            _ => return Err(mismatch()),
        }
        Ok(())
    }

    /// Sets one value at start-up (params file, `-p`): read-only parameters are allowed.
    pub fn set_initial(&mut self, name: &str, value: ParameterValue) -> Result<(), String> {
        self.check(name, &value)?;
        self.values.insert(name.to_string(), value);
        Ok(())
    }

    /// Sets one value at run time; read-only parameters are refused.
    pub fn set(&mut self, name: &str, value: ParameterValue) -> Result<(), String> {
        if self.specs.iter().any(|s| s.name == name && s.read_only) {
            return Err(format!("parameter '{name}' is read-only while running (set it in the params file and restart)"));
        }
        self.set_initial(name, value)
    }

    /// The value of a declared parameter, or its default if the type ever mismatched.
    fn value(&self, name: &str) -> ParameterValue {
        let default = self.specs.iter().find(|s| s.name == name).map(|s| s.default.clone());
        match (self.values.get(name), default) {
            (Some(v), Some(d)) if v.to_parameter_type() == d.to_parameter_type() => v.clone(),
            (_, Some(d)) => d,
            (_, None) => ParameterValue::NotSet,
        }
    }

    /// The typed settings of the current values.
    pub fn settings(&self) -> Settings {
        let int = |n: &str| match self.value(n) {
            ParameterValue::Integer(v) => v,
            _ => 0,
        };
        let string = |n: &str| match self.value(n) {
            ParameterValue::String(v) => v,
            _ => String::new(),
        };
        let double = |n: &str| match self.value(n) {
            ParameterValue::Double(v) => v,
            _ => 1.0,
        };
        Settings {
            iterations: int("iterations") as usize,
            model_path: PathBuf::from(string("model_path")),
            step_gains: !matches!(self.value("step_gains"), ParameterValue::Boolean(false)),
            priors: Category::ALL
                .iter()
                .map(|c| (*c, PathBuf::from(string(&format!("priors.{}", c.name())))))
                .collect(),
            shapes_dir: PathBuf::from(string("shapes_dir")),
            num_points: int("num_points") as usize,
            max_batch: int("max_batch") as usize,
            queue_depth: int("queue_depth") as usize,
            frame_policy: if string("frame_policy") == "all" { FramePolicy::All } else { FramePolicy::Latest },
            pair_timeout: Duration::from_millis(int("pair_timeout_ms") as u64),
            input_qos: QosChoice::parse(&string("input_qos")).unwrap_or(QosChoice::Reliable),
            output_qos: QosChoice::parse(&string("output_qos")).unwrap_or(QosChoice::Reliable),
            diagnostics_period: Duration::from_secs_f64(double("diagnostics_period")),
            seed: int("seed") as u64,
            tracking: matches!(self.value("tracking"), ParameterValue::Boolean(true)),
            tracker: crate::track::TrackerConfig {
                max_age: Duration::from_millis(int("track_max_age_ms") as u64),
                min_fit: double("track_min_fit"),
                iterations: int("track_iterations") as usize,
            },
        }
    }

    /// The ROS descriptor of a parameter (unknown names get an empty, read-only one).
    pub fn describe(&self, name: &str) -> raw::ParameterDescriptor {
        let Some(s) = self.specs.iter().find(|s| s.name == name) else {
            return ParameterDescriptor::unknown(name).into();
        };
        let (range, constraints) = match &s.kind {
            Kind::Integer { min, max } => (
                NumericRange::IntegerRange { from_value: *min, to_value: *max, step: 1 },
                format!("integer in [{min}, {max}]"),
            ),
            Kind::Double { min, max } => (
                NumericRange::FloatingPointRange { from_value: *min, to_value: *max, step: 0.0 },
                format!("in [{min}, {max}]"),
            ),
            Kind::Choice(c) => (NumericRange::NotSpecified, format!("one of: {}", c.join(", "))),
            Kind::Path => (NumericRange::NotSpecified, "a readable file path".to_string()),
            Kind::Bool => (NumericRange::NotSpecified, "true or false".to_string()),
        };
        ParameterDescriptor {
            name: s.name.clone(),
            param_type: s.default.to_parameter_type(),
            description: s.description.clone(),
            additional_constraints: constraints,
            read_only: s.read_only,
            dynamic_typing: false,
            range,
        }
        .into()
    }

    /// The ROS type code of a parameter (`NOT_SET` when undeclared).
    pub fn type_code(&self, name: &str) -> u8 {
        self.values.get(name).map(|v| v.to_parameter_type() as u8).unwrap_or(ParameterType::NotSet as u8)
    }

    /// Loads the entries of a params file that name this node, matched as rcl does:
    /// `/**`, `/**/<name>`, or its fully qualified name (a leading `/` may be omitted).
    pub fn apply_file(&mut self, path: &std::path::Path, fq_name: &str) -> Result<(), String> {
        let sets = crate::ros::yaml::load_file(path).map_err(|e| e.to_string())?;
        let base = fq_name.rsplit('/').next().unwrap_or(fq_name);
        for (node, params) in sets {
            let matches = node == "/**"
                || node == format!("/**/{base}")
                || node.trim_start_matches('/') == fq_name.trim_start_matches('/');
            if !matches {
                continue;
            }
            for (name, value) in params {
                if name == "use_sim_time" {
                    continue; // every ROS node has it; ours follows the wall clock only
                }
                self.set_initial(&name, value).map_err(|e| format!("{}: {e}", path.display()))?;
            }
        }
        Ok(())
    }
}

impl Default for ParamTable {
    fn default() -> Self {
        ParamTable::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_ranges_and_types_are_enforced() {
        let mut t = ParamTable::new();
        let s = t.settings();
        assert_eq!(s.iterations, 4);
        assert_eq!(s.frame_policy, FramePolicy::Latest);
        assert_eq!(s.priors[&Category::Mug], PathBuf::from("config/priors/mug.ply"));
        assert!(t.set("iterations", ParameterValue::Integer(11)).unwrap_err().contains("outside [1, 10]"));
        assert!(t.set("iterations", ParameterValue::Integer(0)).is_err());
        assert!(t.set("iterations", ParameterValue::Double(2.0)).unwrap_err().contains("Integer"));
        assert!(t.set("frame_policy", ParameterValue::String("some".into())).is_err());
        assert!(t.set("input_qos", ParameterValue::String("sensor_data".into())).unwrap_err().contains("read-only"));
        assert!(t.set("nope", ParameterValue::Integer(1)).unwrap_err().contains("not declared"));
        assert!(!s.tracking);
        assert!(t.set("tracking", ParameterValue::Integer(1)).unwrap_err().contains("not Integer"));
        assert!(t.set("track_min_fit", ParameterValue::Double(1.5)).is_err());
        t.set("tracking", ParameterValue::Boolean(true)).unwrap();
        t.set("track_max_age_ms", ParameterValue::Integer(250)).unwrap();
        assert_eq!((s.tracker.min_fit, s.tracker.iterations), (0.25, 1));
        assert!(t.set("track_iterations", ParameterValue::Integer(0)).is_err());
        t.set("track_min_fit", ParameterValue::Double(0.4)).unwrap();
        t.set("track_iterations", ParameterValue::Integer(2)).unwrap();
        let s = t.settings();
        assert!(s.tracking);
        assert_eq!(s.tracker.max_age, Duration::from_millis(250));
        assert_eq!((s.tracker.min_fit, s.tracker.iterations), (0.4, 2));
        t.set("iterations", ParameterValue::Integer(2)).unwrap();
        t.set("frame_policy", ParameterValue::String("all".into())).unwrap();
        t.set_initial("input_qos", ParameterValue::String("sensor_data".into())).unwrap();
        let s = t.settings();
        assert_eq!((s.iterations, s.frame_policy, s.input_qos), (2, FramePolicy::All, QosChoice::SensorData));
        let d = t.describe("iterations");
        assert_eq!(d.integer_range.len(), 1);
        assert_eq!((d.integer_range[0].from_value, d.integer_range[0].to_value), (1, 10));
        assert!(!d.description.is_empty());
        assert!(t.describe("input_qos").read_only);
    }

    #[test]
    fn the_shipped_params_file_loads() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/georef.yaml");
        let mut t = ParamTable::new();
        t.apply_file(std::path::Path::new(path), "/georef_refiner").unwrap();
        assert_eq!(t.settings().iterations, 4);
        let mut other = ParamTable::new();
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("bad.yaml");
        std::fs::write(&bad, "georef_refiner:\n  ros__parameters:\n    iterations: 42\n").unwrap();
        assert!(other.apply_file(&bad, "/georef_refiner").unwrap_err().contains("outside"));
        // Entries for other nodes are ignored.
        std::fs::write(&bad, "other_node:\n  ros__parameters:\n    iterations: 42\n").unwrap();
        other.apply_file(&bad, "/georef_refiner").unwrap();
    }
}
