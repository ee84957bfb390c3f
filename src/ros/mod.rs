//! The live ROS 2 node `georef_refiner` on ros2-client (RustDDS) and tokio, plus
//! `georef play` and `georef record`.
//!
//! Data path: three DDS subscriptions → intake task (pairing by header stamp, bounded
//! wait) → bounded [`queue::FrameQueue`] → worker thread (`PoseRefiner::refine_batch`,
//! never on a DDS task) → publishers. Parameters are served by [`param_server`]. The
//! ROS layer never sees tensors.

pub mod args;
pub mod bench;
pub mod context;
pub mod engine;
pub mod goodbye;
pub mod graph;
pub mod logging;
pub mod node;
pub mod param_server;
pub mod params;
pub mod qos;
pub mod play;
pub mod queue;
pub mod record;
pub mod rosout;
pub mod raw;
pub mod shutdown;
pub mod soak;
pub mod stats;
pub mod yaml;
