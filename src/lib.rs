//! georef: online category-level pose refinement (GeoReF, CVPR 2024) for ROS 2.
//!
//! The data path, one module per stage:
//! DDS ([`ros`]) or MCAP ([`bag`]) → messages ([`msgs`]) → frames of point clouds and
//! detections ([`frame`]) → refiner ([`refine`]: sampling, focalization, iterations) →
//! network ([`model`], candle) → poses → publish / write bag / metrics ([`eval`]).
//! The model knows nothing of ROS; the ROS layer knows nothing of tensors.

pub mod atomic;
pub mod bag;
pub mod calibrate;
pub mod eval;
pub mod frame;
pub mod fuzzing;
pub mod geometry;
pub mod icp;
pub mod memory;
pub mod model;
pub mod msgs;
pub mod priors;
pub mod real275;
pub mod refine;
pub mod replay;
pub mod ros;
pub mod status;
pub mod synth;
pub mod track;
pub mod train;
