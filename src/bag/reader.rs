//! The streaming bag reader.

use super::{BagError, MESSAGE_ENCODING};
use crate::msgs::{from_cdr, RosMessage};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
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

/// Streams a bag's messages in file order (rosbag2 and [`super::BagWriter`] write them
/// in log-time order), holding at most one chunk in memory.
///
/// A truncated or corrupt file yields every message before the damage and then one
/// `Err`, after which the iterator ends; it never panics.
pub struct BagReader<R: Read = BufReader<File>> {
    inner: mcap::io::MessageReader<R>,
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
        let options = mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(limit);
        BagReader {
            inner: mcap::io::MessageReader::new_with_options(source, options),
        }
    }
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
        self.inner
            .next()
            .map(|r| r.map(BagMessage).map_err(BagError::from))
    }
}
