//! REAL275 → replayable bag: the NOCS on-disk layout (depth and mask PNGs, meta
//! files, label pickles) plus CATRE's initial-pose file, read without Python.

pub mod bag;
pub mod convert;
pub mod dataset;
pub mod depth;
pub mod init;
pub mod label;
pub mod messages;
pub mod meta;
pub mod pickle;
pub mod rle;
