//! Synthetic REAL275-like scenes from the real REAL275 object models.
//!
//! [`SceneGenerator`] renders frames of 3–6 objects resting on a table in front of a
//! 640×480 depth camera with the REAL275 intrinsics: surfel splatting with a z-buffer
//! ([`render`]), distance-dependent depth noise and missing pixels, perturbed
//! segmentation masks and SPD-like initial estimates ([`noise`]). Frames are a pure
//! function of the seed and the frame index, so training can draw them on the fly
//! and bags are reproducible. [`observe`] renders one object at a given pose;
//! [`sequence`] moves a camera around one static scene.
//! `docs/synth.md` states the method and every default.

pub mod model;
pub mod noise;
pub mod render;
pub mod scene;
pub mod sequence;
pub mod surface;

pub use model::{ModelError, ModelLibrary, ObjectModel, Split};
pub use noise::{InitNoise, MaskNoise, SensorNoise};
pub use scene::{observe, Frame, Observation, SceneConfig, SceneError, SceneGenerator, SceneObject};
