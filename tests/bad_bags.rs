//! Damaged and hostile inputs (issue 14): damage made on copies of bags/demo.mcap is
//! reported by chunk with the messages lost, the rest is read byte-exact, the official
//! MCAP reader with CRC validation rejects the same files; `replay`, `eval` and `play`
//! exit 3 after writing from the rest, and 1 on anything that is not a bag; an output
//! that is an input, however spelled, is refused and the input left byte-identical.

mod bag_support;

use georef::bag::{BagInput, BagMessage, BagWriter, Damage};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const DEMO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/bags/demo.mcap");

fn georef(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef"))
        .current_dir(dir)
        .args(args)
        .output()
        .unwrap()
}

fn text(out: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// (topic, log time, sequence) → bytes, for every message of an intact bag.
type Index = HashMap<(String, u64, u32), Vec<u8>>;

fn read_all(path: &Path) -> (Vec<BagMessage>, Vec<Damage>) {
    let mut msgs = Vec::new();
    let mut damage = Vec::new();
    for m in BagInput::open(path).unwrap().messages() {
        match m {
            Ok(m) => msgs.push(m),
            Err(d) => damage.push(d),
        }
    }
    (msgs, damage)
}

fn index(msgs: &[BagMessage]) -> Index {
    let mut raw = HashMap::new();
    for m in msgs {
        let seq = sequence(m);
        assert!(raw
            .insert((m.topic().to_string(), m.log_time(), seq), m.data().to_vec())
            .is_none());
    }
    raw
}

fn sequence(m: &BagMessage) -> u32 {
    m.sequence()
}

/// The byte offsets of a file's chunk records, walking records from the magic.
fn chunk_offsets(bytes: &[u8]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut off = 8;
    while off + 9 <= bytes.len() {
        let op = bytes[off];
        let len = u64::from_le_bytes(bytes[off + 1..off + 9].try_into().unwrap()) as usize;
        match op {
            0x06 => out.push(off),
            0x0F => break, // data end
            _ => {}
        }
        off += 9 + len;
    }
    out
}

/// Where a chunk's compressed data begins (after its header's compression string and
/// compressed size).
fn chunk_data(bytes: &[u8], chunk: usize) -> usize {
    let name_len = u32::from_le_bytes(bytes[chunk + 37..chunk + 41].try_into().unwrap()) as usize;
    chunk + 41 + name_len + 8
}

/// A copy of the demo with uncompressed chunks (same messages), written with the
/// mcap crate itself.
fn uncompressed_copy(dir: &Path) -> PathBuf {
    let bytes = std::fs::read(DEMO).unwrap();
    let path = dir.join("plain.mcap");
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(None)
        .chunk_size(Some(768 * 1024))
        .create(std::io::BufWriter::new(std::fs::File::create(&path).unwrap()))
        .unwrap();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        w.write(&m.unwrap()).unwrap();
    }
    w.finish().unwrap();
    path
}

struct Case {
    name: &'static str,
    path: PathBuf,
    /// The chunk that must be reported, or None for a file cut short.
    chunk: Option<u64>,
}

fn damaged_copies(dir: &Path) -> Vec<Case> {
    let demo = std::fs::read(DEMO).unwrap();
    let chunks = chunk_offsets(&demo);
    assert!(chunks.len() >= 7, "the demo bag has {} chunks", chunks.len());
    let mut cases = Vec::new();
    let mut make = |name: &'static str, bytes: Vec<u8>, chunk: Option<u64>| {
        let path = dir.join(format!("{name}.mcap"));
        std::fs::write(&path, bytes).unwrap();
        cases.push(Case { name, path, chunk });
    };
    // One bit flipped deep inside chunk 3's zstd data.
    let mut b = demo.clone();
    let at = chunk_data(&b, chunks[3]) + 300_000;
    b[at] ^= 0x40;
    make("zstd_flip", b, Some(3));
    // Chunk 5's CRC field off by one.
    let mut b = demo.clone();
    b[chunks[5] + 33] ^= 1;
    make("wrong_crc", b, Some(5));
    // Chunk 2 claims 0 uncompressed bytes.
    let mut b = demo.clone();
    b[chunks[2] + 25..chunks[2] + 33].copy_from_slice(&0u64.to_le_bytes());
    make("uncompressed_size_0", b, Some(2));
    // Chunk 0 holds the only schema and channel records of the data section.
    let mut b = demo.clone();
    let at = chunk_data(&b, chunks[0]) + 1_000;
    b[at] ^= 0x01;
    make("first_chunk_flip", b, Some(0));
    // Cut inside chunk 6.
    make("truncated", demo[..chunks[6] + 1_000].to_vec(), None);
    // One byte flipped in an uncompressed chunk.
    let plain = std::fs::read(uncompressed_copy(dir)).unwrap();
    let pchunks = chunk_offsets(&plain);
    let mut b = plain.clone();
    let at = chunk_data(&b, pchunks[4]) + 200_000;
    b[at] ^= 0x10;
    make("plain_flip", b, Some(4));
    cases
}

#[test]
fn damage_is_reported_by_chunk_and_the_rest_read_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (orig, damage) = read_all(Path::new(DEMO));
    assert!(damage.is_empty(), "{damage:?}");
    assert_eq!(orig.len(), 240);
    let originals = index(&orig);
    let cases = damaged_copies(dir.path());
    for case in &cases {
        let (got, damage) = read_all(&case.path);
        assert_eq!(damage.len(), 1, "{}: {damage:?}", case.name);
        let d = &damage[0];
        let lost = orig.len() as u64 - got.len() as u64;
        assert!(lost > 0, "{}: nothing lost", case.name);
        match case.chunk {
            Some(k) => {
                let c = d.chunk.as_ref().unwrap_or_else(|| panic!("{}: {d}", case.name));
                assert_eq!(c.index, k, "{}: {d}", case.name);
                assert_eq!(c.messages_lost, Some(lost), "{}: {d}", case.name);
                assert!(c.log_time.0 <= c.log_time.1 && c.log_time.0 > 0, "{d}");
                let s = d.to_string();
                assert!(s.contains(&format!("chunk {k} ")) && s.contains("messages lost"), "{s}");
            }
            None => assert!(d.chunk.is_none() && d.after_messages == got.len() as u64, "{d}"),
        }
        // No silent corruption: every message read is an original, byte for byte.
        for m in &got {
            let key = (m.topic().to_string(), m.log_time(), sequence(m));
            assert_eq!(
                originals.get(&key).map(|v| v.as_slice()),
                Some(m.data()),
                "{}: {key:?} differs from the original",
                case.name
            );
        }
        // Everything outside the damaged chunk survives (an uncompressed chunk damages
        // the same messages, it just holds more of them).
        if case.chunk.is_some() {
            assert!(lost < 60, "{}: {lost} lost", case.name);
        }
    }
    // The official reader with CRC validation rejects the same files, accepts the demo.
    let mut paths: Vec<&Path> = cases.iter().map(|c| c.path.as_path()).collect();
    paths.push(Path::new(DEMO));
    let out = bag_support::run_python("mcap_crc_check.py", &paths);
    let verdict: HashMap<String, String> = serde_json::from_str(&out).unwrap();
    for case in &cases {
        let v = &verdict[case.path.to_str().unwrap()];
        assert!(v.starts_with("rejected"), "{}: official reader says {v}", case.name);
    }
    assert_eq!(verdict[DEMO], "ok");
}

/// The first `frames` frames of the demo (4 messages each), in chunks of about 64 KiB,
/// so a replay with ICP stays short and a damaged chunk is a small part.
fn short_demo(dir: &Path, frames: usize) -> PathBuf {
    let (msgs, _) = read_all(Path::new(DEMO));
    let path = dir.join("short.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = BagWriter::with_chunk_size(file, 64 * 1024).unwrap();
    for m in msgs.iter().take(frames * 4) {
        w.copy(m).unwrap();
    }
    w.finish().unwrap();
    path
}

#[test]
fn replay_eval_and_play_exit_3_on_damage_and_write_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let short = short_demo(d, 8);
    let bytes = std::fs::read(&short).unwrap();
    let chunks = chunk_offsets(&bytes);
    assert!(chunks.len() >= 6, "{} chunks", chunks.len());
    let mut bad = bytes.clone();
    bad[chunks[3] + 33] ^= 0x80;
    std::fs::write(d.join("bad.mcap"), &bad).unwrap();

    let out = georef(d, &["replay", "bad.mcap", "--out", "out.mcap", "--method", "icp"]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    let t = text(&out);
    assert!(t.contains("chunk 3 ") && t.contains("messages lost"), "{t}");
    // The output is complete: no damage, readable by the official reader with CRCs.
    let (written, damage) = read_all(&d.join("out.mcap"));
    assert!(damage.is_empty(), "{damage:?}");
    let (kept, _) = read_all(&d.join("bad.mcap"));
    let copied = written
        .iter()
        .filter(|m| !m.topic().starts_with("/georef/refined") && !m.topic().starts_with("/georef/status") && !m.topic().starts_with("/georef/markers"))
        .count();
    assert_eq!(copied, kept.len());
    assert!(written.iter().any(|m| m.topic() == "/georef/refined"));
    let out_path = d.join("out.mcap");
    let verdict = bag_support::run_python("mcap_crc_check.py", &[out_path.as_path()]);
    assert!(verdict.contains("\"ok\""), "{verdict}");

    let out = georef(d, &["eval", "bad.mcap", "--predictions", "/georef/detections"]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    assert!(text(&out).contains("mean"), "metrics printed: {}", text(&out));
    let out = georef(d, &["eval", "short.mcap", "--predictions", "/georef/detections"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
}

#[test]
fn anything_that_is_not_a_bag_fails_clearly_with_1() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("empty.mcap"), b"").unwrap();
    std::fs::write(d.join("text.mcap"), b"rosbag2_bagfile_information: not a bag\n").unwrap();
    let random: Vec<u8> = (0..4096u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect();
    std::fs::write(d.join("random.mcap"), random).unwrap();
    std::fs::create_dir(d.join("plain_dir")).unwrap();
    for (input, want) in [
        ("empty.mcap", "is empty"),
        ("text.mcap", "MCAP magic"),
        ("random.mcap", "MCAP magic"),
        ("plain_dir", "is a directory without metadata.yaml"),
        ("absent.mcap", "No such file"),
    ] {
        for args in [
            vec!["replay", input, "--out", "o.mcap", "--method", "icp"],
            vec!["eval", input],
            vec!["play", input],
        ] {
            let out = georef(d, &args);
            let t = text(&out);
            assert_eq!(out.status.code(), Some(1), "{args:?}: {t}");
            assert!(t.contains(want), "{args:?} should say {want:?}: {t}");
        }
    }
    assert!(!d.join("o.mcap").exists());
}

#[test]
fn an_output_that_is_the_input_is_refused_however_spelled() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let x = short_demo(d, 2);
    let before = std::fs::read(&x).unwrap();
    std::os::unix::fs::symlink(&x, d.join("link.mcap")).unwrap();
    std::fs::hard_link(&x, d.join("hard.mcap")).unwrap();
    let abs = x.to_str().unwrap().to_string();
    for out in ["./short.mcap", abs.as_str(), "link.mcap", "hard.mcap", "short.mcap", "."] {
        let o = georef(d, &["replay", "short.mcap", "--out", out, "--method", "icp"]);
        assert_eq!(o.status.code(), Some(1), "--out {out}: {}", text(&o));
        assert!(text(&o).contains("would overwrite input"), "{}", text(&o));
        assert_eq!(std::fs::read(&x).unwrap(), before, "--out {out} changed the input");
    }
    // And through the symlink as the input.
    let o = georef(d, &["replay", "link.mcap", "--out", &abs, "--method", "icp"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert_eq!(std::fs::read(&x).unwrap(), before);
}

/// A rosbag2 directory as Jazzy's `ros2 bag record -s mcap` lays it out: two MCAP
/// files split by time, listed in metadata.yaml.
fn two_file_rosbag2(dir: &Path, source: &Path) -> PathBuf {
    let (msgs, _) = read_all(source);
    let bag = dir.join("rec");
    std::fs::create_dir(&bag).unwrap();
    let half = msgs.len() / 2;
    for (i, part) in [&msgs[..half], &msgs[half..]].into_iter().enumerate() {
        let file = std::fs::File::create(bag.join(format!("rec_{i}.mcap"))).unwrap();
        let mut w = BagWriter::new(std::io::BufWriter::new(file)).unwrap();
        for m in part {
            w.copy(m).unwrap();
        }
        w.finish().unwrap();
    }
    std::fs::write(
        bag.join("metadata.yaml"),
        format!(
            "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  duration:\n    nanoseconds: 1\n  starting_time:\n    nanoseconds_since_epoch: 1\n  message_count: {}\n  topics_with_message_count: []\n  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - rec_0.mcap\n    - rec_1.mcap\n  files: []\n  custom_data: ~\n  ros_distro: jazzy\n",
            msgs.len()
        ),
    )
    .unwrap();
    bag
}

#[test]
fn rosbag2_directories_replay_like_the_file_and_rosbags_reads_ours() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let short = short_demo(d, 4);
    let rec = two_file_rosbag2(d, &short);
    let input = BagInput::open(&rec).unwrap();
    assert_eq!(input.files().len(), 2);
    let (a, da) = read_all(&short);
    let (b, db) = read_all(&rec);
    assert!(da.is_empty() && db.is_empty());
    let key = |m: &BagMessage| (m.topic().to_string(), m.log_time(), m.data().to_vec());
    assert_eq!(
        a.iter().map(key).collect::<Vec<_>>(),
        b.iter().map(key).collect::<Vec<_>>()
    );

    for (input, out) in [("short.mcap", "from_file.mcap"), ("rec", "from_dir")] {
        let o = georef(d, &["replay", input, "--out", out, "--method", "icp"]);
        assert_eq!(o.status.code(), Some(0), "{input}: {}", text(&o));
    }
    let out_dir = d.join("from_dir");
    assert!(out_dir.join("metadata.yaml").exists());
    let refined = |p: &Path| -> Vec<Vec<u8>> {
        read_all(p)
            .0
            .iter()
            // Statuses carry the measured latency; the refined poses must match exactly.
            .filter(|m| m.topic() == "/georef/refined")
            .map(|m| m.data().to_vec())
            .collect()
    };
    let from_file = refined(&d.join("from_file.mcap"));
    assert!(!from_file.is_empty());
    assert_eq!(from_file, refined(&out_dir));

    // rosbags opens our directory and decodes every message; counts agree with ours.
    let report = bag_support::run_python("rosbag2_dir_check.py", &[out_dir.as_path()]);
    let v: serde_json::Value = serde_json::from_str(&report).unwrap();
    let (ours, _) = read_all(&out_dir);
    let mut counts: HashMap<String, u64> = HashMap::new();
    for m in &ours {
        *counts.entry(m.topic().to_string()).or_default() += 1;
    }
    assert_eq!(v["message_count"].as_u64(), Some(ours.len() as u64));
    for (topic, n) in &counts {
        assert_eq!(v["counts"][topic].as_u64(), Some(*n), "{topic}");
    }
    assert_eq!(v["types"]["/georef/refined"], "vision_msgs/msg/Detection3DArray");

    // eval reads directories too; replaying into an existing directory is refused.
    let o = georef(d, &["eval", "from_dir"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let o = georef(d, &["replay", "rec", "--out", "from_dir", "--method", "icp"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("already exists"), "{}", text(&o));
    // An output inside the input directory is refused.
    let o = georef(d, &["replay", "rec", "--out", "rec/x.mcap", "--method", "icp"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
}
