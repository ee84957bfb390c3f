//! The streaming bag reader.

use super::{BagError, MESSAGE_ENCODING};
use crate::msgs::{from_cdr, RosMessage};
use mcap::read::ChannelAccumulator;
use mcap::records::{op, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::borrow::Cow;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

/// The largest record (or decompressed chunk) the reader accepts by default: a corrupt
/// length field then fails with an error instead of a huge allocation.
pub const DEFAULT_RECORD_LIMIT: usize = 512 << 20;

/// One message read from a bag, with its channel.
#[derive(Debug, Clone)]
pub struct BagMessage(mcap::Message<'static>);

impl BagMessage {
    /// The topic.
    pub fn topic(&self) -> &str {
        &self.0.channel.topic
    }

    /// The schema name (`sensor_msgs/msg/PointCloud2`), empty when the channel has none.
    pub fn schema_name(&self) -> &str {
        self.0
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.as_str())
            .unwrap_or("")
    }

    /// Log time, ns since the epoch.
    pub fn log_time(&self) -> u64 {
        self.0.log_time
    }

    /// The publisher's sequence number as recorded.
    pub fn sequence(&self) -> u32 {
        self.0.sequence
    }

    /// Publish time, ns since the epoch.
    pub fn publish_time(&self) -> u64 {
        self.0.publish_time
    }

    /// The serialized message (CDR with encapsulation header for ROS 2 bags).
    pub fn data(&self) -> &[u8] {
        &self.0.data
    }

    /// The channel's metadata (`offered_qos_profiles`, …).
    pub fn metadata(&self) -> &std::collections::BTreeMap<String, String> {
        &self.0.channel.metadata
    }

    /// Whether the message is of ROS type `M` in CDR.
    pub fn is<M: RosMessage>(&self) -> bool {
        self.0.channel.message_encoding == MESSAGE_ENCODING && self.schema_name() == M::ros_name()
    }

    /// Decodes the message as `M`, after checking that its channel says it is one.
    pub fn decode<M: RosMessage>(&self) -> Result<M, BagError> {
        if !self.is::<M>() {
            return Err(BagError::WrongType {
                topic: self.topic().to_string(),
                actual: self.schema_name().to_string(),
                encoding: self.0.channel.message_encoding.clone(),
                expected: M::ros_name(),
            });
        }
        from_cdr(&self.0.data).map_err(|source| BagError::Decode {
            topic: self.topic().to_string(),
            log_time: self.log_time(),
            source,
        })
    }

    pub(super) fn raw(&self) -> &mcap::Message<'static> {
        &self.0
    }
}

/// A chunk whose content does not match what it declares (CRC, sizes, compression,
/// records, log-time range). Its messages are dropped; reading goes on with the next
/// record, whose position the chunk's own record length gives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkDamage {
    /// The chunk's position among the file's chunks, from 0.
    pub index: u64,
    /// The log-time range the chunk header declares, ns.
    pub log_time: (u64, u64),
    /// Messages lost: the entries of the message index records after the chunk, or
    /// `None` when the file has none.
    pub messages_lost: Option<u64>,
    /// What does not match.
    pub reason: String,
}

impl std::fmt::Display for ChunkDamage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "chunk {} (log time {}..{} ns) is damaged, ",
            self.index, self.log_time.0, self.log_time.1
        )?;
        match self.messages_lost {
            Some(n) => write!(f, "{n} messages lost: ")?,
            None => write!(f, "its messages are lost (no message index to count them): ")?,
        }
        write!(f, "{}", self.reason)
    }
}

/// Streams a bag's messages in file order (rosbag2 and [`super::BagWriter`] write them
/// in log-time order), holding at most one chunk in memory.
///
/// Everything the file declares is checked against what is there: chunk CRCs, the
/// data-section and summary CRCs, compressed and uncompressed sizes, inner record
/// lengths, log-time ranges. A damaged chunk yields one `Err(BagError::DamagedChunk)`
/// in its place and reading goes on after it; any other `Err` (truncation, a bad
/// record outside chunks, a CRC over a whole section) is the last item. It never panics
/// and never allocates more than the record limit for one record.
pub struct BagReader<R: Read = BufReader<File>> {
    source: R,
    linear: LinearReader,
    channels: ChannelAccumulator<'static>,
    limit: usize,
    /// Messages of the chunk just read, and damage to report, in file order.
    queue: VecDeque<Result<BagMessage, BagError>>,
    /// A damaged chunk whose message indexes (which follow it) are still being counted.
    damaged: Option<ChunkDamage>,
    chunks: u64,
    /// Whether a damaged chunk was reported: the data-section CRC then fails too, and
    /// says nothing new.
    chunk_damage_seen: bool,
    past_data_end: bool,
    done: bool,
}

impl BagReader<BufReader<File>> {
    /// Opens a bag file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref();
        let file = File::open(path).map_err(|source| BagError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Ok(BagReader::new(BufReader::with_capacity(1 << 20, file)))
    }
}

impl<R: Read> BagReader<R> {
    /// Reads from any byte source with [`DEFAULT_RECORD_LIMIT`].
    pub fn new(source: R) -> Self {
        Self::with_record_limit(source, DEFAULT_RECORD_LIMIT)
    }

    /// Reads with a custom limit on record and decompressed chunk sizes.
    pub fn with_record_limit(source: R, limit: usize) -> Self {
        let options = LinearReaderOptions::default()
            .with_record_length_limit(limit)
            .with_emit_chunks(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true);
        BagReader {
            source,
            linear: LinearReader::new_with_options(options),
            channels: ChannelAccumulator::default(),
            limit,
            queue: VecDeque::new(),
            damaged: None,
            chunks: 0,
            chunk_damage_seen: false,
            past_data_end: false,
            done: false,
        }
    }

    /// Learns the schemas and channels of a file's summary section (its records, as
    /// they lie between the summary start and the footer) before reading, so that a
    /// damaged chunk that held the only definitions in the data section costs its own
    /// messages only. Records that do not parse are skipped: the summary is checked
    /// again (CRC included) when the reader reaches it.
    pub fn preload_channels(&mut self, summary: &[u8]) {
        let mut rest = summary;
        while rest.len() >= 9 {
            let opcode = rest[0];
            let len = u64::from_le_bytes(rest[1..9].try_into().expect("8 bytes"));
            if len > (rest.len() - 9) as u64 {
                return;
            }
            let (record, tail) = rest[9..].split_at(len as usize);
            rest = tail;
            if opcode == op::SCHEMA || opcode == op::CHANNEL {
                let _ = self.plain(opcode, record);
            }
        }
    }

    /// Handles one record of the data section (or the summary, which repeats schemas
    /// and channels and is not re-checked).
    fn record(&mut self, opcode: u8, data: &[u8]) -> Result<(), BagError> {
        if opcode == op::MESSAGE_INDEX {
            if let Some(d) = &mut self.damaged {
                if let Ok(Record::MessageIndex(index)) = super::lengths::parse_record(opcode, data) {
                    *d.messages_lost.get_or_insert(0) += index.records.len() as u64;
                }
            }
            return Ok(());
        }
        if let Some(d) = self.damaged.take() {
            self.queue.push_back(Err(BagError::DamagedChunk(d)));
        }
        if self.past_data_end {
            return Ok(());
        }
        match opcode {
            op::CHUNK => {
                let index = self.chunks;
                self.chunks += 1;
                let (range, result) = match super::lengths::parse_record(opcode, data) {
                    Ok(Record::Chunk { header, data }) => (
                        (header.message_start_time, header.message_end_time),
                        self.chunk(&header, &data),
                    ),
                    Ok(_) => ((0, 0), Err("not a chunk record".to_string())),
                    Err(e) => ((0, 0), Err(e.to_string())),
                };
                match result {
                    Ok(messages) => self.queue.extend(messages.into_iter().map(Ok)),
                    Err(reason) => {
                        self.chunk_damage_seen = true;
                        self.damaged = Some(ChunkDamage {
                            index,
                            log_time: range,
                            messages_lost: None,
                            reason,
                        })
                    }
                }
            }
            op::DATA_END => self.past_data_end = true,
            _ => {
                if let Some(m) = self.plain(opcode, data)? {
                    self.queue.push_back(Ok(m));
                }
            }
        }
        Ok(())
    }

    /// A schema, channel or message record; other records are skipped.
    fn plain(&mut self, opcode: u8, data: &[u8]) -> Result<Option<BagMessage>, BagError> {
        match super::lengths::parse_record(opcode, data)? {
            Record::Schema { header, data } => {
                self.channels
                    .add_schema(header, Cow::Owned(data.into_owned()))?;
            }
            Record::Channel(channel) => self.channels.add_channel(channel)?,
            Record::Message { header, data } => {
                let channel = self.channels.get(header.channel_id).ok_or(
                    mcap::McapError::UnknownChannel(header.sequence, header.channel_id),
                )?;
                return Ok(Some(BagMessage(mcap::Message {
                    channel,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: Cow::Owned(data.into_owned()),
                })));
            }
            _ => {}
        }
        Ok(None)
    }

    /// Checks and unpacks one chunk; any mismatch refuses all of it, so a damaged chunk
    /// never contributes a message, nor a schema or channel.
    fn chunk(
        &mut self,
        header: &mcap::records::ChunkHeader,
        compressed: &[u8],
    ) -> Result<Vec<BagMessage>, String> {
        let declared = header.uncompressed_size;
        if declared > self.limit as u64 {
            return Err(format!(
                "declares {declared} uncompressed bytes, over the limit of {}",
                self.limit
            ));
        }
        let body = match header.compression.as_str() {
            "" => compressed.to_vec(),
            "zstd" => bounded_decompress(zstd::stream::read::Decoder::new(compressed), declared)?,
            "lz4" => bounded_decompress(lz4::Decoder::new(compressed), declared)?,
            other => return Err(format!("unknown compression {other:?}")),
        };
        if body.len() as u64 != declared {
            return Err(format!(
                "declares {declared} uncompressed bytes but holds {}{}",
                body.len(),
                if body.len() as u64 > declared { " or more" } else { "" }
            ));
        }
        if header.uncompressed_crc != 0 {
            let actual = crc32fast::hash(&body);
            if actual != header.uncompressed_crc {
                return Err(format!(
                    "CRC mismatch: declared {:08x}, content {actual:08x}",
                    header.uncompressed_crc
                ));
            }
        }
        // Structure first, so a chunk whose records do not fit adds nothing.
        let mut records = Vec::new();
        let mut rest = &body[..];
        while !rest.is_empty() {
            if rest.len() < 9 {
                return Err(format!("{} stray bytes at the end of the records", rest.len()));
            }
            let opcode = rest[0];
            let len = u64::from_le_bytes(rest[1..9].try_into().expect("8 bytes"));
            if len > (rest.len() - 9) as u64 {
                return Err(format!(
                    "record (opcode {opcode:#04x}) of {len} bytes runs past the chunk's end"
                ));
            }
            let (record, tail) = rest[9..].split_at(len as usize);
            rest = tail;
            if let Record::Message { header: m, .. } =
                super::lengths::parse_record(opcode, record).map_err(|e| e.to_string())?
            {
                if m.log_time < header.message_start_time || m.log_time > header.message_end_time {
                    return Err(format!(
                        "a message's log time {} is outside the declared range",
                        m.log_time
                    ));
                }
            }
            records.push((opcode, record));
        }
        let mut messages = Vec::new();
        for (opcode, record) in records {
            if let Some(m) = self.plain(opcode, record).map_err(|e| e.to_string())? {
                messages.push(m);
            }
        }
        Ok(messages)
    }
}

/// Decompresses at most one byte more than declared, so a chunk that claims less than
/// it holds is caught without unbounded output.
fn bounded_decompress<D: Read>(
    decoder: std::io::Result<D>,
    declared: u64,
) -> Result<Vec<u8>, String> {
    let decoder = decoder.map_err(|e| format!("decompression: {e}"))?;
    // The declared size is a claim: reserve only what the input could plausibly give
    // at once and let real output grow the buffer.
    let mut out = Vec::with_capacity(declared.min(1 << 20) as usize);
    decoder
        .take(declared + 1)
        .read_to_end(&mut out)
        .map_err(|e| format!("decompression: {e}"))?;
    Ok(out)
}

impl<R: Read> BagReader<R> {
    /// Yields the messages in log-time order even where the file's order strays from it
    /// by fewer than `window` messages (the reorder buffer holds that many). rosbag2 and
    /// our writer write in log-time order already; this serves bags merged or recorded
    /// from several sources. An error still comes after every message read before it.
    pub fn in_log_time_order(self, window: usize) -> LogTimeOrdered<R> {
        LogTimeOrdered {
            inner: self,
            window: window.max(1),
            heap: BinaryHeap::new(),
            error: None,
            seq: 0,
        }
    }
}

/// A bag's messages in log-time order (see [`BagReader::in_log_time_order`]).
pub struct LogTimeOrdered<R: Read> {
    inner: BagReader<R>,
    window: usize,
    heap: BinaryHeap<Reverse<(u64, u64, Queued)>>,
    error: Option<BagError>,
    seq: u64,
}

/// A message in the reorder buffer; ties in log time keep file order via the sequence.
struct Queued(BagMessage);

impl PartialEq for Queued {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Queued {
    fn cmp(&self, _: &Self) -> std::cmp::Ordering {
        std::cmp::Ordering::Equal
    }
}

impl<R: Read> Iterator for LogTimeOrdered<R> {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        while self.error.is_none() && self.heap.len() < self.window {
            match self.inner.next() {
                Some(Ok(m)) => {
                    self.heap.push(Reverse((m.log_time(), self.seq, Queued(m))));
                    self.seq += 1;
                }
                // Reading goes on after a damaged chunk: report it at once.
                Some(Err(e @ BagError::DamagedChunk(_))) => return Some(Err(e)),
                Some(Err(e)) => self.error = Some(e),
                None => break,
            }
        }
        match self.heap.pop() {
            Some(Reverse((_, _, Queued(m)))) => Some(Ok(m)),
            None => self.error.take().map(Err),
        }
    }
}

impl<R: Read> Iterator for BagReader<R> {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(item) = self.queue.pop_front() {
                return Some(item);
            }
            if self.done {
                return self.damaged.take().map(|d| Err(BagError::DamagedChunk(d)));
            }
            let event = match self.linear.next_event() {
                None => {
                    self.done = true;
                    continue;
                }
                // Every message is read by the data end; the damage is already reported.
                Some(Err(mcap::McapError::BadDataCrc { .. })) if self.chunk_damage_seen => {
                    self.done = true;
                    continue;
                }
                Some(Err(e)) => Err(BagError::from(e)),
                Some(Ok(LinearReadEvent::ReadRequest(need))) => {
                    let read = loop {
                        match self.source.read(self.linear.insert(need)) {
                            Ok(n) => break Ok(n),
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                            Err(e) => break Err(e),
                        }
                    };
                    match read {
                        Ok(n) => {
                            self.linear.notify_read(n);
                            continue;
                        }
                        Err(e) => Err(BagError::from(mcap::McapError::from(e))),
                    }
                }
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    let data = data.to_vec();
                    self.record(opcode, &data)
                }
            };
            if let Err(e) = event {
                // Anything but a damaged chunk leaves no reliable place to go on from.
                self.done = true;
                if let Some(d) = self.damaged.take() {
                    self.queue.push_back(Err(BagError::DamagedChunk(d)));
                }
                self.queue.push_back(Err(e));
            }
        }
    }
}
