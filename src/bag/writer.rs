//! The bag writer.

use super::{
    BagError, BagMessage, Qos, MESSAGE_ENCODING, PROFILE, QOS_METADATA_KEY, SCHEMA_ENCODING,
};
use crate::msgs::{to_cdr, RosMessage};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use crate::atomic::{AtomicDir, AtomicFile, OutputError};
use std::path::Path;

/// The chunk size rosbag2's MCAP storage uses by default (768 KiB).
pub const DEFAULT_CHUNK_SIZE: u64 = 768 * 1024;

struct ChannelInfo {
    id: u16,
    type_name: String,
    sequence: u32,
    /// The `offered_qos_profiles` YAML, for a rosbag2 directory's metadata.
    qos_yaml: String,
    count: u64,
}

/// Where [`BagWriter::finish`] puts the finished file.
enum Target {
    /// A single MCAP file written under a temporary name.
    File(AtomicFile),
    /// A rosbag2 directory: the MCAP file in a staging directory, plus metadata.yaml.
    Dir { dir: AtomicDir, file_name: String },
}

/// Writes messages to an MCAP file in the rosbag2 layout (see the module docs).
///
/// Call [`BagWriter::finish`] at the end: it writes the summary and index that make the
/// file seekable. Dropping the writer also finishes it, but without reporting errors.
pub struct BagWriter<W: Write + Seek = BufWriter<File>> {
    inner: mcap::Writer<W>,
    channels: HashMap<String, ChannelInfo>,
    /// Topics in the order they were declared (metadata.yaml lists them so).
    topic_order: Vec<String>,
    schemas: HashMap<String, u16>,
    target: Option<Target>,
    /// First and last log time written.
    times: Option<(u64, u64)>,
}

impl BagWriter<BufWriter<File>> {
    /// Creates a bag file, written under a temporary name in the same directory and
    /// renamed to `path` by [`BagWriter::finish`]: until then `path` keeps what it held,
    /// and an interrupted run leaves no half bag under it.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref();
        let file = AtomicFile::create(path).map_err(output_error)?;
        let handle = file.try_clone_file().map_err(output_error)?;
        let mut w = BagWriter::new(BufWriter::new(handle))?;
        w.target = Some(Target::File(file));
        Ok(w)
    }

    /// Creates a rosbag2 directory (what `ros2 bag record -s mcap` writes): one MCAP
    /// file `<name>_0.mcap` and a `metadata.yaml`, staged under a temporary name and
    /// renamed to `path` by [`BagWriter::finish`]. `path` must not exist or be empty.
    pub fn create_dir(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref();
        let dir = AtomicDir::create(path).map_err(output_error)?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "bag".into());
        let file_name = format!("{name}_0.mcap");
        let file_path = dir.staging().join(&file_name);
        let file = File::create(&file_path).map_err(|source| BagError::Io {
            path: file_path.display().to_string(),
            source,
        })?;
        let mut w = BagWriter::new(BufWriter::new(file))?;
        w.target = Some(Target::Dir { dir, file_name });
        Ok(w)
    }

    /// A rosbag2 directory when `path` has no `.mcap` suffix, else a single file.
    pub fn create_for(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref();
        if is_file_path(path) {
            Self::create(path)
        } else {
            Self::create_dir(path)
        }
    }
}

/// Whether an output path names a single MCAP file (`.mcap` suffix) rather than a
/// rosbag2 directory.
pub fn is_file_path(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

fn output_error(e: OutputError) -> BagError {
    match e {
        OutputError::Io { path, source } => BagError::Io { path, source },
        other => BagError::Output(other),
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
            topic_order: Vec::new(),
            schemas: HashMap::new(),
            target: None,
            times: None,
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
            let qos_yaml = qos.copied().unwrap_or_default().to_rosbag2_yaml();
            metadata.insert(QOS_METADATA_KEY.to_string(), qos_yaml.clone());
            let id = self
                .inner
                .add_channel(schema_id, topic, MESSAGE_ENCODING, &metadata)?;
            self.channels.insert(
                topic.to_string(),
                ChannelInfo {
                    id,
                    type_name: type_name.to_string(),
                    sequence: 0,
                    qos_yaml,
                    count: 0,
                },
            );
            self.topic_order.push(topic.to_string());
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
        info.count += 1;
        self.inner.write_to_known_channel(&header, &data)?;
        self.saw(log_time);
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
                    qos_yaml: channel
                        .metadata
                        .get(QOS_METADATA_KEY)
                        .cloned()
                        .unwrap_or_else(|| Qos::default().to_rosbag2_yaml()),
                    count: 0,
                },
            );
            self.topic_order.push(channel.topic.clone());
        }
        let info = self.channels.get_mut(&channel.topic).expect("inserted above");
        info.count += 1;
        let id = info.id;
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: raw.sequence,
            log_time: raw.log_time,
            publish_time: raw.publish_time,
        };
        self.inner.write_to_known_channel(&header, &raw.data)?;
        self.saw(raw.log_time);
        Ok(())
    }

    fn saw(&mut self, t: u64) {
        let (a, b) = self.times.get_or_insert((t, t));
        *a = (*a).min(t);
        *b = (*b).max(t);
    }

    /// Writes the summary and closes the MCAP file; a file or directory made by
    /// [`BagWriter::create`] or [`BagWriter::create_dir`] is synced and renamed into
    /// place now. Returns the sink.
    pub fn finish(mut self) -> Result<W, BagError> {
        self.inner.finish()?;
        let target = self.target.take();
        let metadata = match &target {
            Some(Target::Dir { file_name, .. }) => Some(self.metadata_yaml(file_name)),
            _ => None,
        };
        let mut sink = self.inner.into_inner();
        sink.flush().map_err(|e| BagError::Mcap(e.into()))?;
        match (target, metadata) {
            (Some(Target::File(file)), _) => file.commit().map_err(output_error)?,
            (Some(Target::Dir { dir, .. }), Some(text)) => {
                let index = dir.staging().join(super::METADATA_FILE);
                std::fs::write(&index, text).map_err(|source| BagError::Io {
                    path: index.display().to_string(),
                    source,
                })?;
                dir.commit().map_err(output_error)?;
            }
            _ => {}
        }
        Ok(sink)
    }

    /// The rosbag2 `metadata.yaml` (version 9, as Jazzy writes) of this bag, whose one
    /// file is `file_name`.
    fn metadata_yaml(&self, file_name: &str) -> String {
        use std::fmt::Write as _;
        let (start, end) = self.times.unwrap_or((0, 0));
        let duration = end - start;
        let total: u64 = self.channels.values().map(|c| c.count).sum();
        let mut s = String::from("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n");
        let _ = write!(
            s,
            "  duration:\n    nanoseconds: {duration}\n  starting_time:\n    nanoseconds_since_epoch: {start}\n  message_count: {total}\n  topics_with_message_count:\n"
        );
        for topic in &self.topic_order {
            let c = &self.channels[topic];
            let qos: String = c
                .qos_yaml
                .lines()
                .map(|l| format!("          {l}\n"))
                .collect();
            let _ = write!(
                s,
                "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles:\n{qos}        type_description_hash: \"\"\n      message_count: {}\n",
                yaml_str(topic),
                yaml_str(&c.type_name),
                c.count
            );
        }
        let _ = write!(
            s,
            "  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - {f}\n  files:\n    - path: {f}\n      starting_time:\n        nanoseconds_since_epoch: {start}\n      duration:\n        nanoseconds: {duration}\n      message_count: {total}\n  custom_data: ~\n  ros_distro: jazzy\n",
            f = yaml_str(file_name)
        );
        s
    }
}

/// A YAML scalar: plain when safe, else double-quoted.
fn yaml_str(v: &str) -> String {
    let plain = !v.is_empty()
        && v.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/_-.".contains(c));
    if plain {
        v.to_string()
    } else {
        format!("{:?}", v)
    }
}
