//! The bag writer.

use super::{
    BagError, BagMessage, Qos, MESSAGE_ENCODING, PROFILE, QOS_METADATA_KEY, SCHEMA_ENCODING,
};
use crate::msgs::{to_cdr, RosMessage};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

/// The chunk size rosbag2's MCAP storage uses by default (768 KiB).
pub const DEFAULT_CHUNK_SIZE: u64 = 768 * 1024;

struct ChannelInfo {
    id: u16,
    type_name: String,
    sequence: u32,
}

/// Writes messages to an MCAP file in the rosbag2 layout (see the module docs).
///
/// Call [`BagWriter::finish`] at the end: it writes the summary and index that make the
/// file seekable. Dropping the writer also finishes it, but without reporting errors.
pub struct BagWriter<W: Write + Seek = BufWriter<File>> {
    inner: mcap::Writer<W>,
    channels: HashMap<String, ChannelInfo>,
    schemas: HashMap<String, u16>,
}

impl BagWriter<BufWriter<File>> {
    /// Creates (or truncates) a bag file.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref();
        let file = File::create(path).map_err(|source| BagError::Io {
            path: path.display().to_string(),
            source,
        })?;
        BagWriter::new(BufWriter::new(file))
    }
}

impl<W: Write + Seek> BagWriter<W> {
    /// Starts a bag on any seekable sink (profile `ros2`, zstd chunks).
    pub fn new(sink: W) -> Result<Self, BagError> {
        Self::with_chunk_size(sink, DEFAULT_CHUNK_SIZE)
    }

    /// Starts a bag whose chunks close after about `chunk_size` bytes: smaller chunks
    /// lose less of a file cut short (a reader can only use complete chunks).
    pub fn with_chunk_size(sink: W, chunk_size: u64) -> Result<Self, BagError> {
        let inner = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("georef ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(chunk_size.max(1)))
            .create(sink)?;
        Ok(BagWriter {
            inner,
            channels: HashMap::new(),
            schemas: HashMap::new(),
        })
    }

    /// Declares a topic of type `M` offered with `qos`. Optional: [`BagWriter::write`]
    /// declares unknown topics with [`Qos::default`]; declare first to record another QoS
    /// (camera_info is usually transient local, clouds often sensor-data).
    pub fn add_topic<M: RosMessage>(&mut self, topic: &str, qos: &Qos) -> Result<(), BagError> {
        self.channel_for(
            topic,
            &M::ros_name(),
            M::schema_text().as_bytes(),
            Some(qos),
        )
        .map(|_| ())
    }

    fn channel_for(
        &mut self,
        topic: &str,
        type_name: &str,
        schema_text: &[u8],
        qos: Option<&Qos>,
    ) -> Result<&mut ChannelInfo, BagError> {
        if let Some(existing) = self.channels.get(topic) {
            if existing.type_name != type_name {
                return Err(BagError::TopicTypeClash {
                    topic: topic.to_string(),
                    existing: existing.type_name.clone(),
                    new: type_name.to_string(),
                });
            }
        } else {
            let schema_id = match self.schemas.get(type_name) {
                Some(id) => *id,
                None => {
                    let id = self
                        .inner
                        .add_schema(type_name, SCHEMA_ENCODING, schema_text)?;
                    self.schemas.insert(type_name.to_string(), id);
                    id
                }
            };
            let mut metadata = BTreeMap::new();
            metadata.insert(
                QOS_METADATA_KEY.to_string(),
                qos.copied().unwrap_or_default().to_rosbag2_yaml(),
            );
            let id = self
                .inner
                .add_channel(schema_id, topic, MESSAGE_ENCODING, &metadata)?;
            self.channels.insert(
                topic.to_string(),
                ChannelInfo {
                    id,
                    type_name: type_name.to_string(),
                    sequence: 0,
                },
            );
        }
        Ok(self.channels.get_mut(topic).expect("inserted above"))
    }

    /// Writes one typed message; `log_time` is nanoseconds since the epoch (also used as
    /// its publish time).
    pub fn write<M: RosMessage>(
        &mut self,
        topic: &str,
        log_time: u64,
        msg: &M,
    ) -> Result<(), BagError> {
        let data = to_cdr(msg).map_err(|source| BagError::Encode {
            topic: topic.to_string(),
            source,
        })?;
        let info = self.channel_for(topic, &M::ros_name(), M::schema_text().as_bytes(), None)?;
        let header = mcap::records::MessageHeader {
            channel_id: info.id,
            sequence: info.sequence,
            log_time,
            publish_time: log_time,
        };
        info.sequence = info.sequence.wrapping_add(1);
        self.inner.write_to_known_channel(&header, &data)?;
        Ok(())
    }

    /// Copies a message read from another bag unchanged: same topic, schema, encoding,
    /// channel metadata, times, sequence and bytes (messages of any type or encoding).
    /// Channels get this bag's own ids, so copies mix freely with typed writes.
    pub fn copy(&mut self, msg: &BagMessage) -> Result<(), BagError> {
        let raw = msg.raw();
        let channel = &raw.channel;
        let type_name = msg.schema_name().to_string();
        if let Some(existing) = self.channels.get(&channel.topic) {
            if existing.type_name != type_name {
                return Err(BagError::TopicTypeClash {
                    topic: channel.topic.clone(),
                    existing: existing.type_name.clone(),
                    new: type_name,
                });
            }
        } else {
            let schema_id = match &channel.schema {
                Some(schema) => {
                    self.inner
                        .add_schema(&schema.name, &schema.encoding, &schema.data)?
                }
                None => 0,
            };
            let id = self.inner.add_channel(
                schema_id,
                &channel.topic,
                &channel.message_encoding,
                &channel.metadata,
            )?;
            self.channels.insert(
                channel.topic.clone(),
                ChannelInfo {
                    id,
                    type_name,
                    sequence: 0,
                },
            );
        }
        let id = self.channels[&channel.topic].id;
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: raw.sequence,
            log_time: raw.log_time,
            publish_time: raw.publish_time,
        };
        self.inner.write_to_known_channel(&header, &raw.data)?;
        Ok(())
    }

    /// Writes the summary and closes the MCAP file; returns the sink.
    pub fn finish(mut self) -> Result<W, BagError> {
        self.inner.finish()?;
        Ok(self.inner.into_inner())
    }
}
