//! Training GeoReF: data on the fly from synthetic views of the train instances
//! and/or from recorded bags with ground truth,
//! the release's losses over four detached refinement steps, AdamW with a
//! warm-up + flat + cosine schedule, resumable checkpoints.

pub mod loss;
pub mod noise;
pub mod optim;
pub mod pose;
pub mod batch;
pub mod trainer;
pub mod checkpoint;
pub mod log;
pub mod run;
pub mod data;
pub mod init;
pub mod bags;
pub mod source;
