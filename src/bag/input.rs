//! Opening what a user calls a bag: one MCAP file, or a rosbag2 directory (what
//! `ros2 bag record -s mcap` writes: `metadata.yaml` plus one or more `.mcap` files).
//! Every command that reads bags goes through [`BagInput`], so they all check, merge and
//! report damage the same way.

use super::reader::{BagMessage, BagReader, LogTimeOrdered};
use super::BagError;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// The name of a rosbag2 directory's index file.
pub const METADATA_FILE: &str = "metadata.yaml";

/// Messages held per file to restore log-time order in bags merged from several
/// recordings (camera_info is "the latest", so order matters for it).
const REORDER_WINDOW: usize = 16;

/// The MCAP magic every file starts with.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A bag checked to be one: the MCAP files to read, in order.
#[derive(Debug, Clone)]
pub struct BagInput {
    path: PathBuf,
    files: Vec<PathBuf>,
}

/// Damage found while reading: where, and what was lost. Reading goes on after it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// The MCAP file.
    pub file: PathBuf,
    /// The messages before it that the file yielded.
    pub after_messages: u64,
    /// The chunk, when the damage is confined to one.
    pub chunk: Option<super::ChunkDamage>,
    /// What is wrong (the chunk's reason, or the error that ended the file).
    pub reason: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.chunk {
            Some(c) => write!(f, "{}: {c}", self.file.display()),
            None => write!(
                f,
                "{}: reading stopped after {} messages: {}",
                self.file.display(),
                self.after_messages,
                self.reason
            ),
        }
    }
}

impl BagInput {
    /// Checks that `path` is a bag: a non-empty file starting with the MCAP magic, or a
    /// directory whose `metadata.yaml` lists such files (all present). Nothing else is
    /// read yet.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref();
        let meta = std::fs::metadata(path).map_err(|source| BagError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let files = if meta.is_dir() {
            let index = path.join(METADATA_FILE);
            let text = match std::fs::read_to_string(&index) {
                Ok(t) => t,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    return Err(not_a_bag(
                        path,
                        format!("is a directory without {METADATA_FILE} (not a rosbag2 bag)"),
                    ))
                }
                Err(source) => {
                    return Err(BagError::Io {
                        path: index.display().to_string(),
                        source,
                    })
                }
            };
            let names = relative_file_paths(&text).map_err(|reason| {
                not_a_bag(&index, format!("not a rosbag2 index: {reason}"))
            })?;
            names.iter().map(|n| path.join(n)).collect()
        } else {
            vec![path.to_path_buf()]
        };
        for f in &files {
            check_magic(f)?;
        }
        Ok(BagInput {
            path: path.to_path_buf(),
            files,
        })
    }

    /// The path given to [`BagInput::open`].
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The MCAP files, in reading order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// The total size of the files, bytes.
    pub fn size(&self) -> u64 {
        self.files
            .iter()
            .filter_map(|f| std::fs::metadata(f).ok())
            .map(|m| m.len())
            .sum()
    }

    /// Streams the messages of all files merged in log-time order, with the damage
    /// found in between (see [`Messages`]).
    pub fn messages(&self) -> Messages {
        let bytes = Arc::new(AtomicU64::new(0));
        let sources = self
            .files
            .iter()
            .map(|f| Source {
                path: f.clone(),
                reader: None,
                opened: false,
                head: None,
                yielded: 0,
            })
            .collect();
        Messages {
            sources,
            bytes,
            damage: Vec::new(),
            started: false,
        }
    }
}

fn not_a_bag(path: &Path, reason: impl Into<String>) -> BagError {
    BagError::NotABag {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

fn check_magic(path: &Path) -> Result<(), BagError> {
    let io = |source| BagError::Io {
        path: path.display().to_string(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(io)?;
    if meta.is_dir() {
        return Err(not_a_bag(path, "is a directory, expected an MCAP file"));
    }
    let mut head = Vec::with_capacity(MAGIC.len());
    File::open(path)
        .map_err(io)?
        .take(MAGIC.len() as u64)
        .read_to_end(&mut head)
        .map_err(io)?;
    if head.is_empty() {
        return Err(not_a_bag(path, "is empty, not an MCAP bag"));
    }
    if head != MAGIC {
        return Err(not_a_bag(path, "does not start with the MCAP magic, not an MCAP bag"));
    }
    Ok(())
}

/// The `relative_file_paths` of a rosbag2 `metadata.yaml` (block or flow list), in
/// order. Only this key is read: the rest (topics, counts, times) is in the MCAP files
/// themselves. A file-compressed bag (`compression_mode: FILE`) is refused.
pub fn relative_file_paths(text: &str) -> Result<Vec<String>, String> {
    if !text.contains("rosbag2_bagfile_information:") {
        return Err("no rosbag2_bagfile_information".into());
    }
    let lines: Vec<&str> = text.lines().collect();
    let indent = |l: &str| l.len() - l.trim_start().len();
    let unquote = |v: &str| {
        let v = v.trim();
        v.strip_prefix('"')
            .and_then(|v| v.strip_suffix('"'))
            .or_else(|| v.strip_prefix('\'').and_then(|v| v.strip_suffix('\'')))
            .unwrap_or(v)
            .to_string()
    };
    for l in &lines {
        if let Some(mode) = l.trim().strip_prefix("compression_mode:") {
            let mode = unquote(mode);
            if !mode.is_empty() && !mode.eq_ignore_ascii_case("none") {
                return Err(format!(
                    "compression_mode {mode:?}: decompress the files first (`ros2 bag convert`)"
                ));
            }
        }
    }
    let Some(at) = lines
        .iter()
        .position(|l| l.trim_start().starts_with("relative_file_paths:"))
    else {
        return Err("no relative_file_paths".into());
    };
    let key = lines[at];
    let value = key.trim_start()["relative_file_paths:".len()..].trim();
    let names: Vec<String> = if let Some(flow) = value.strip_prefix('[') {
        let flow = flow
            .strip_suffix(']')
            .ok_or("unterminated relative_file_paths list")?;
        flow.split(',')
            .map(unquote)
            .filter(|s| !s.is_empty())
            .collect()
    } else if value.is_empty() {
        let base = indent(key);
        lines[at + 1..]
            .iter()
            .filter(|l| !l.trim().is_empty())
            .take_while(|l| {
                // rosbag2 writes the items at the key's indentation or deeper.
                indent(l) > base || (indent(l) == base && l.trim_start().starts_with("- "))
            })
            .map(|l| {
                l.trim_start()
                    .strip_prefix("- ")
                    .map(unquote)
                    .ok_or_else(|| format!("unexpected line in relative_file_paths: {l:?}"))
            })
            .collect::<Result<_, _>>()?
    } else {
        return Err(format!("relative_file_paths is {value:?}, expected a list"));
    };
    if names.is_empty() {
        return Err("relative_file_paths is empty".into());
    }
    for n in &names {
        if Path::new(n).is_absolute() || n.split(['/', '\\']).any(|c| c == "..") {
            return Err(format!("file {n:?} is outside the bag directory"));
        }
    }
    Ok(names)
}

/// The summary section's records, found through the footer at the end of the file;
/// `None` when there is no intact footer (a truncated file) or no summary. The file is
/// left at its start.
fn summary_section(file: &mut File) -> Option<Vec<u8>> {
    // Footer: opcode, length 20, summary start, summary offset start, CRC; then magic.
    const TAIL: u64 = 1 + 8 + 20 + 8;
    let len = file.metadata().ok()?.len();
    let result = (|| {
        if len < MAGIC.len() as u64 + TAIL {
            return None;
        }
        let mut tail = [0u8; TAIL as usize];
        file.seek(SeekFrom::Start(len - TAIL)).ok()?;
        file.read_exact(&mut tail).ok()?;
        if tail[0] != mcap::records::op::FOOTER
            || tail[1..9] != 20u64.to_le_bytes()
            || &tail[29..] != MAGIC
        {
            return None;
        }
        let start = u64::from_le_bytes(tail[9..17].try_into().expect("8 bytes"));
        let footer = len - TAIL;
        if start < MAGIC.len() as u64
            || start > footer
            || footer - start > super::DEFAULT_RECORD_LIMIT as u64
        {
            return None;
        }
        let mut summary = vec![0u8; (footer - start) as usize];
        file.seek(SeekFrom::Start(start)).ok()?;
        file.read_exact(&mut summary).ok()?;
        Some(summary)
    })();
    file.seek(SeekFrom::Start(0)).ok()?;
    result
}

/// Counts the bytes read, for progress reports.
struct Counting<R> {
    inner: R,
    count: Arc<AtomicU64>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

type FileReader = LogTimeOrdered<Counting<BufReader<File>>>;

struct Source {
    path: PathBuf,
    reader: Option<FileReader>,
    opened: bool,
    head: Option<BagMessage>,
    yielded: u64,
}

/// A bag's messages in log-time order across its files.
///
/// `Err(Damage)` items report damage (a damaged chunk, a file cut short) and never end
/// the stream: what is left of that file, and the other files, still follow. So any
/// `Err` means the input was damaged and what was read is incomplete.
pub struct Messages {
    sources: Vec<Source>,
    bytes: Arc<AtomicU64>,
    damage: Vec<Damage>,
    started: bool,
}

impl Messages {
    /// Bytes read so far from all files.
    pub fn bytes_read(&self) -> u64 {
        self.bytes.load(Ordering::Relaxed)
    }

    /// Pulls the next message of source `i` into its head, queueing damage met on the way.
    fn refill(&mut self, i: usize) {
        let src = &mut self.sources[i];
        if !src.opened {
            src.opened = true;
            match File::open(&src.path) {
                Ok(mut f) => {
                    let summary = summary_section(&mut f);
                    let counting = Counting {
                        inner: BufReader::with_capacity(1 << 20, f),
                        count: self.bytes.clone(),
                    };
                    let mut reader = BagReader::new(counting);
                    if let Some(summary) = summary {
                        reader.preload_channels(&summary);
                    }
                    src.reader = Some(reader.in_log_time_order(REORDER_WINDOW));
                }
                Err(e) => self.damage.push(Damage {
                    file: src.path.clone(),
                    after_messages: 0,
                    chunk: None,
                    reason: e.to_string(),
                }),
            }
        }
        while let Some(reader) = &mut src.reader {
            match reader.next() {
                Some(Ok(m)) => {
                    src.head = Some(m);
                    return;
                }
                Some(Err(BagError::DamagedChunk(c))) => self.damage.push(Damage {
                    file: src.path.clone(),
                    after_messages: src.yielded,
                    reason: c.reason.clone(),
                    chunk: Some(c),
                }),
                Some(Err(e)) => {
                    self.damage.push(Damage {
                        file: src.path.clone(),
                        after_messages: src.yielded,
                        chunk: None,
                        reason: e.to_string(),
                    });
                    src.reader = None;
                }
                None => src.reader = None,
            }
        }
    }
}

impl Iterator for Messages {
    type Item = Result<BagMessage, Damage>;

    fn next(&mut self) -> Option<Self::Item> {
        if !self.started {
            self.started = true;
            for i in 0..self.sources.len() {
                self.refill(i);
            }
        }
        if !self.damage.is_empty() {
            return Some(Err(self.damage.remove(0)));
        }
        // Few files: a scan is cheaper than a heap. Ties go to the earlier file.
        let i = (0..self.sources.len())
            .filter(|&i| self.sources[i].head.is_some())
            .min_by_key(|&i| self.sources[i].head.as_ref().map(|m| m.log_time()))?;
        let m = self.sources[i].head.take().expect("filtered on head");
        self.sources[i].yielded += 1;
        self.refill(i);
        Some(Ok(m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_jazzy_metadata_file_lists() {
        let jazzy = "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  relative_file_paths:\n    - b_0.mcap\n    - \"b_1.mcap\"\n  files:\n    - path: b_0.mcap\n      message_count: 3\n  compression_format: \"\"\n  compression_mode: \"\"\n";
        assert_eq!(relative_file_paths(jazzy).unwrap(), ["b_0.mcap", "b_1.mcap"]);
        let flush = "rosbag2_bagfile_information:\n  relative_file_paths:\n  - a.mcap\n  files: []\n";
        assert_eq!(relative_file_paths(flush).unwrap(), ["a.mcap"]);
        let flow = "rosbag2_bagfile_information:\n  relative_file_paths: [a.mcap, 'b.mcap']\n";
        assert_eq!(relative_file_paths(flow).unwrap(), ["a.mcap", "b.mcap"]);
    }

    #[test]
    fn refuses_what_it_cannot_read() {
        for (text, want) in [
            ("hello: 1\n", "no rosbag2"),
            ("rosbag2_bagfile_information:\n  version: 9\n", "no relative_file_paths"),
            ("rosbag2_bagfile_information:\n  relative_file_paths: []\n", "empty"),
            ("rosbag2_bagfile_information:\n  relative_file_paths:\n    - ../x.mcap\n", "outside"),
            ("rosbag2_bagfile_information:\n  relative_file_paths:\n    - /x.mcap\n", "outside"),
            ("rosbag2_bagfile_information:\n  compression_mode: FILE\n  relative_file_paths:\n    - x.mcap.zstd\n", "compression_mode"),
        ] {
            let e = relative_file_paths(text).unwrap_err();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}
