//! The GeoReF network in candle (feature net, HS-layers, heads), ignorant of ROS.
//!
//! API CONTRACT (owned by the model work; the refiner and training code against it):
//! - `Config` (serde; presets `paper` and `compact`), saved as JSON beside weights.
//! - `GeoRef::new(&Config, VarBuilder)`; `GeoRef::load(config, weights_path, device)`
//!   for safetensors or a PyTorch checkpoint, validating names and shapes.
//! - `GeoRef::forward(obs, prior, size) -> HeadOutputs`: fast inference path.
//!   `obs`: (B, N, 3) focalized observed points (O - t0); `prior`: (B, N, 3) focalized
//!   prior points R0 (s0 ⊙ p); `size`: (B, 3) current size s0. All f32.
//! - `GeoRef::forward_train(...)`: the differentiable path, same outputs.
//! - `GeoRef::forward_with_features(...)`: also returns the step's dense features.
