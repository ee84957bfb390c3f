//! MCAP bags in the layout rosbag2 (Jazzy, `rosbag2_storage_mcap`) writes, so that
//! `ros2 bag`, Foxglove and the official MCAP readers open ours and we open theirs.
//!
//! - header profile `ros2`;
//! - one schema per type: name `package/msg/Type`, encoding `ros2msg`, data the full
//!   definition with dependencies ([`crate::msgs::RosMessage::schema_text`]);
//! - one channel per topic: message encoding `cdr`, metadata `offered_qos_profiles`
//!   (the YAML rosbag2 writes, see [`Qos`]);
//! - messages: the CDR encapsulation header + little-endian CDR body, log time = the
//!   time the message was received (we use its header stamp), in zstd chunks.
//!
//! [`BagWriter`] writes typed messages (and copies raw ones); [`BagReader`] streams
//! messages in file order (or, with a bounded reorder window, log-time order) with
//! bounded memory and turns a truncated or corrupt file into
//! the messages before the damage plus one error.

mod input;
mod lengths;
mod qos;
mod reader;
mod writer;

pub use input::{relative_file_paths, BagInput, Damage, Messages, METADATA_FILE};
pub use qos::{Durability, History, Qos, Reliability};
pub use reader::{BagMessage, BagReader, ChunkDamage, LogTimeOrdered, DEFAULT_RECORD_LIMIT};
pub use writer::{is_file_path, BagWriter, DEFAULT_CHUNK_SIZE};

/// The MCAP profile of ROS 2 bags.
pub const PROFILE: &str = "ros2";
/// The schema encoding of `.msg` definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// The message encoding of serialized ROS 2 messages.
pub const MESSAGE_ENCODING: &str = "cdr";
/// The channel metadata key rosbag2 stores the publishers' QoS under.
pub const QOS_METADATA_KEY: &str = "offered_qos_profiles";

/// What can go wrong reading or writing a bag.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file could not be opened or created.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP layer failed (truncated file, bad record, CRC mismatch, …).
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A record's length field claims more bytes than the record holds.
    #[error("record (opcode {opcode:#04x}): {what} of {len} bytes runs past the record's end ({available} bytes left)")]
    RecordLength {
        /// The record's opcode.
        opcode: u8,
        /// The field.
        what: &'static str,
        /// Its declared length.
        len: u64,
        /// Bytes left in the record at that field.
        available: u64,
    },
    /// One chunk is damaged; reading goes on after it.
    #[error("{0}")]
    DamagedChunk(ChunkDamage),
    /// The path is not a bag (empty, no MCAP magic, a directory without metadata.yaml).
    #[error("{path}: {reason}")]
    NotABag {
        /// The path.
        path: String,
        /// Why not.
        reason: String,
    },
    /// A message did not decode as the type its topic should carry.
    #[error("message on {topic} at log time {log_time}: {source}")]
    Decode {
        /// The topic.
        topic: String,
        /// Its log time, ns.
        log_time: u64,
        /// The decoder's complaint.
        source: crate::msgs::CdrError,
    },
    /// A message's schema or encoding is not the one the caller asked for.
    #[error(
        "message on {topic} is {actual:?} (encoding {encoding:?}), expected {expected:?} as cdr"
    )]
    WrongType {
        /// The topic.
        topic: String,
        /// The channel's schema name.
        actual: String,
        /// Its message encoding.
        encoding: String,
        /// The type asked for.
        expected: String,
    },
    /// A message could not be encoded.
    #[error("encoding a message for {topic}: {source}")]
    Encode {
        /// The topic.
        topic: String,
        /// The encoder's complaint.
        source: crate::msgs::CdrError,
    },
    /// The output cannot be put in place (it names an input, or exists).
    #[error(transparent)]
    Output(#[from] crate::atomic::OutputError),
    /// One topic used with two types.
    #[error("topic {topic} already carries {existing}, cannot also write {new}")]
    TopicTypeClash {
        /// The topic.
        topic: String,
        /// The type it has.
        existing: String,
        /// The type asked for.
        new: String,
    },
}
