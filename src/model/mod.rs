//! The GeoReF network in candle (feature net, HS-layers, heads), ignorant of ROS.
//!
//! Two forward paths compute the same outputs: [`GeoRef::forward_train`], candle modules
//! named as the release's state dict (trainable through a `VarMap`), and
//! [`GeoRef::forward`], fused CPU kernels on row-major buffers with every cloud of the
//! batch stacked so that each 1x1 conv is one gemm.

pub mod amx;
mod config;
mod conv;
mod cpu;
mod fast;
mod feat_net;
mod georef;
mod head;
mod hs_layer;
pub mod hs_op;
pub mod kernels;
pub mod knn;
mod lat;
mod net;
mod weights;

pub use config::{Config, ConfigError};
pub use cpu::{CpuMode, CpuModeError, CPU_MODE_ENV};
pub use georef::{DenseFeatures, GeoRef, HeadOutputs};
pub use weights::{load_checkpoint, validate_shapes, WeightsError};
