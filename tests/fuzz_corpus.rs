//! Every kept fuzz input (fuzz/corpus/<target>/*, the minimised corpora, and
//! fuzz/artifacts/<target>/*, every crash, timeout or leak the fuzzers found) goes
//! through the same entry points as the cargo-fuzz targets, on the stable toolchain, so
//! a fixed crash stays fixed. Each file runs under a watchdog; the whole set is small
//! (a few hundred KB) and runs in seconds.
//!
//! `cargo test --test fuzz_corpus -- --ignored write_seeds` regenerates the seed inputs
//! (`seed-*` files) the corpora started from.

use georef::bag::{BagInput, BagWriter};
use georef::fuzzing::{run, TARGETS};
use georef::msgs::georef_msgs::ObjectCloudArray;
use georef::msgs::pointcloud::{decode_xyz, encode_xyz, encode_xyz_with, EncodeLayout};
use georef::msgs::sensor_msgs::{CameraInfo, PointField};
use georef::msgs::to_cdr;
use georef::msgs::vision_msgs::Detection3DArray;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The largest single allocation an input may cause: libFuzzer's `-malloc_limit_mb`
/// (from `-rss_limit_mb=2048`) catches a 4 GiB reservation, the stable toolchain's
/// allocator would quietly overcommit it, so this test watches the requests itself.
const ALLOCATION_LIMIT: usize = 256 << 20;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
    /// Bytes allocated minus bytes freed on this thread: what a leak leaves behind.
    static NET: Cell<isize> = const { Cell::new(0) };
}

/// The system allocator, noting each thread's largest request and net allocation.
struct Watch;

unsafe impl GlobalAlloc for Watch {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size(), layout.size() as isize);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note(0, -(layout.size() as isize));
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size(), layout.size() as isize);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size, new_size as isize - layout.size() as isize);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn note(size: usize, net: isize) {
    let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
    let _ = NET.try_with(|n| n.set(n.get() + net));
}

#[global_allocator]
static WATCH: Watch = Watch;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(entries) => entries
            .map(|e| e.unwrap().path())
            .filter(|p| p.is_file())
            .collect(),
        Err(_) => Vec::new(),
    };
    out.sort();
    out
}

#[test]
fn every_corpus_and_crash_file_runs_cleanly() {
    let mut total = 0;
    for target in TARGETS {
        let corpus = files(&fuzz_dir().join("corpus").join(target));
        assert!(!corpus.is_empty(), "fuzz/corpus/{target} is empty");
        let crashes = files(&fuzz_dir().join("artifacts").join(target));
        for path in corpus.into_iter().chain(crashes) {
            let data = std::fs::read(&path).unwrap();
            let (tx, rx) = std::sync::mpsc::channel();
            let name = path.display().to_string();
            std::thread::spawn(move || {
                let ok = std::panic::catch_unwind(|| run(target, &data)).is_ok();
                // Again, now that anything initialised once per process or thread is: whatever
                // the second run leaves allocated on this thread, it leaked (LeakSanitizer's
                // finding, on the stable toolchain).
                NET.with(|n| n.set(0));
                let _ = std::panic::catch_unwind(|| run(target, &data));
                let _ = tx.send((ok, LARGEST.with(Cell::get), NET.with(Cell::get)));
            });
            match rx.recv_timeout(Duration::from_secs(20)) {
                Ok((true, largest, leaked)) => {
                    assert!(largest <= ALLOCATION_LIMIT, "{name} made a {largest}-byte allocation in target {target}");
                    assert!(leaked <= 0, "{name} leaked {leaked} bytes in target {target}");
                }
                Ok((false, _, _)) => panic!("{name} panicked in target {target}"),
                Err(_) => panic!("{name} took over 20 s (two runs) in target {target}"),
            }
            total += 1;
        }
    }
    assert!(total >= TARGETS.len());
}

#[test]
fn the_corpora_stay_small() {
    let mut bytes = 0;
    for sub in ["corpus", "artifacts"] {
        for target in TARGETS {
            for f in files(&fuzz_dir().join(sub).join(target)) {
                bytes += std::fs::metadata(f).unwrap().len();
            }
        }
    }
    assert!(bytes < 4 << 20, "fuzz corpora and artifacts hold {bytes} bytes");
}

/// Writes the seed inputs: small real messages and files of every kind the targets read.
#[test]
#[ignore = "regenerates fuzz/corpus/*/seed-*"]
fn write_seeds() {
    let seed = |target: &str, name: &str, data: &[u8]| {
        let dir = fuzz_dir().join("corpus").join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(format!("seed-{name}")), data).unwrap();
    };
    // One frame of the demo bag, its clouds cut to 16 points each.
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/demo.mcap");
    let msgs: Vec<_> = BagInput::open(&demo)
        .unwrap()
        .messages()
        .take(4)
        .map(|m| m.unwrap())
        .collect();
    let mut info = None;
    let mut clouds = None;
    let mut arrays = Vec::new();
    for m in &msgs {
        if m.is::<CameraInfo>() {
            info = Some(m.decode::<CameraInfo>().unwrap());
        } else if m.is::<ObjectCloudArray>() {
            let mut c = m.decode::<ObjectCloudArray>().unwrap();
            for oc in &mut c.clouds {
                let pts = decode_xyz(&oc.cloud).unwrap();
                oc.cloud = encode_xyz(oc.cloud.header.clone(), &pts[..pts.len().min(16)]);
            }
            clouds = Some(c);
        } else {
            arrays.push((m.topic().to_string(), m.decode::<Detection3DArray>().unwrap()));
        }
    }
    let (info, clouds) = (info.unwrap(), clouds.unwrap());
    for chunk_size in [1u64 << 20, 256] {
        let mut w = BagWriter::with_chunk_size(std::io::Cursor::new(Vec::new()), chunk_size).unwrap();
        w.write("/camera/camera_info", 1, &info).unwrap();
        w.write("/georef/object_clouds", 2, &clouds).unwrap();
        for (i, (topic, a)) in arrays.iter().enumerate() {
            w.write(topic, 3 + i as u64, a).unwrap();
        }
        let bytes = w.finish().unwrap().into_inner();
        seed("mcap", &format!("frame-chunk{chunk_size}"), &bytes);
    }
    seed("cdr", "camera_info", &to_cdr(&info).unwrap());
    seed("cdr", "object_clouds", &to_cdr(&clouds).unwrap());
    for (topic, a) in &arrays {
        seed("cdr", &topic.replace('/', "_"), &to_cdr(a).unwrap());
    }
    let pts = decode_xyz(&clouds.clouds[0].cloud).unwrap();
    // The tracker's alignment: every object of the frame, seen again 5 mm to the right.
    let mut track = Vec::new();
    for oc in &clouds.clouds {
        let pts = decode_xyz(&oc.cloud).unwrap();
        for shift in [0.0f32, 0.005] {
            track.extend_from_slice(&(pts.len() as u16).to_le_bytes());
            for p in &pts {
                for v in [p.x + shift, p.y, p.z] {
                    track.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    seed("track", "frame", &track);
    // The final alignment: the first object at its centroid, a mug's prior, 10 cm.
    let n = pts.len().max(1) as f32;
    let c = pts.iter().fold([0.0f32; 3], |a, p| [a[0] + p.x / n, a[1] + p.y / n, a[2] + p.z / n]);
    let mut align = vec![5u8];
    for v in [0.1f32, 0.2, 0.0, c[0], c[1], c[2], 0.1, 0.1, 0.1] {
        align.extend_from_slice(&v.to_le_bytes());
    }
    for p in &pts {
        for v in [p.x, p.y, p.z] {
            align.extend_from_slice(&v.to_le_bytes());
        }
    }
    seed("align", "object", &align);
    // The same through the choice among the mug's prior and instance shapes.
    align[0] |= 0x80;
    seed("align", "shapes", &align);
    seed("pointcloud", "plain", &to_cdr(&clouds.clouds[0].cloud).unwrap());
    let layout = EncodeLayout {
        datatype: PointField::FLOAT64,
        offsets: [16, 24, 0],
        point_step: 40,
        row_padding: 3,
        height: 2,
        is_bigendian: true,
    };
    let mut c = encode_xyz_with(Default::default(), &pts, &layout).unwrap();
    seed("pointcloud", "float64-be-rows", &to_cdr(&c).unwrap());
    c.fields.push(PointField {
        name: "rgb".into(),
        offset: 8,
        datatype: PointField::UINT32,
        count: 1,
    });
    seed("pointcloud", "extra-field", &to_cdr(&c).unwrap());
    // Params and metadata files.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    seed("params_yaml", "georef", &std::fs::read(root.join("config/georef.yaml")).unwrap());
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("b");
    let mut w = BagWriter::create_dir(&bag).unwrap();
    w.write("/camera/camera_info", 1, &info).unwrap();
    w.finish().unwrap();
    seed("params_yaml", "metadata", &std::fs::read(bag.join("metadata.yaml")).unwrap());
    // A prior cut to 16 vertices, binary and ASCII.
    let ply = std::fs::read(root.join("config/priors/mug.ply")).unwrap();
    let end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&ply[..end]).replace("element vertex 1024", "element vertex 16");
    let mut small = header.clone().into_bytes();
    small.extend_from_slice(&ply[end..end + 16 * 12]);
    seed("ply", "binary", &small);
    let mut ascii = header.replace("binary_little_endian", "ascii");
    for v in ply[end..end + 16 * 12].chunks_exact(12) {
        let f = |i: usize| f32::from_le_bytes(v[i..i + 4].try_into().unwrap());
        ascii += &format!("{} {} {}\n", f(0), f(4), f(8));
    }
    seed("ply", "ascii", ascii.as_bytes());
    seed(
        "pickle",
        "label",
        &std::fs::read(root.join("../shared/fixtures/real275_mini/REAL/real_test/scene_1/0000_label.pkl")).unwrap(),
    );
    for name in ["label_p2_np1", "label_p3_np2", "label_p4_np2"] {
        let pkl = root.join(format!("tests/data/real275/{name}.pkl"));
        seed("pickle", name, &std::fs::read(pkl).unwrap());
    }
}
