//! The GeoReF network in candle (feature net, HS-layers, heads), ignorant of ROS.
//!
//! PLACEHOLDER API (the model work replaces the bodies and may add items, but keeps
//! these signatures so the refiner and training can code against them).

use candle_core::{Device, Result, Tensor};
use std::path::Path;

/// Network widths and sizes; saved as JSON beside every weights file we ship.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Config {}

impl Config {
    /// The release's exact widths (loads `real275_model.pth` and the parity fixture).
    pub fn paper() -> Config {
        todo!()
    }
    /// Narrow widths for fast CPU inference.
    pub fn compact() -> Config {
        todo!()
    }
    /// Number of observed (and of prior) points per cloud the heads were built for.
    pub fn num_points(&self) -> usize {
        todo!()
    }
}

/// The heads' raw outputs of one refinement step, each with the batch first.
#[derive(Debug, Clone)]
pub struct HeadOutputs {
    /// (B, 6): the two rot6d vectors (a, b).
    pub rot6d: Tensor,
    /// (B, 3): the image-space translation update (vx, vy, vz).
    pub dt: Tensor,
    /// (B, 3): the size update Δs (metres).
    pub ds: Tensor,
}

/// The GeoReF network.
pub struct GeoRef {}

impl GeoRef {
    /// Loads weights (safetensors or a PyTorch checkpoint) for the given config.
    pub fn load(_cfg: &Config, _weights: &Path, _device: &Device) -> anyhow::Result<GeoRef> {
        todo!()
    }
    /// The config this network was built with.
    pub fn config(&self) -> &Config {
        todo!()
    }
    /// Fast inference: `obs` (B, N, 3) = O - t0, `prior` (B, N, 3) = R0 (s0 ⊙ p),
    /// `size` (B, 3) = s0, all f32.
    pub fn forward(&self, _obs: &Tensor, _prior: &Tensor, _size: &Tensor) -> Result<HeadOutputs> {
        todo!()
    }
}
