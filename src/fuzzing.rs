//! Entry points that take arbitrary bytes, shared by the cargo-fuzz targets in `fuzz/`
//! and by `tests/fuzz_corpus.rs`, which replays every kept corpus and crash file through
//! them on the stable toolchain. Each runs the same code the commands and the node run on
//! untrusted input and must return (an error is fine) without panicking, hanging or
//! allocating more than the input justifies.

use crate::bag::{relative_file_paths, BagReader};
use crate::frame::{parse_detection, parse_ground_truth, Pairer};
use crate::msgs::from_cdr;
use crate::msgs::georef_msgs::ObjectCloudArray;
use crate::msgs::pointcloud::{decode_xyz, point_count};
use crate::msgs::sensor_msgs::{CameraInfo, PointCloud2};
use crate::msgs::vision_msgs::Detection3DArray;

/// The record limit used while fuzzing MCAP: the product's 512 MiB would let the fuzzer
/// spend its memory on one honest-looking length claim rather than on finding bugs.
pub const FUZZ_RECORD_LIMIT: usize = 16 << 20;

/// The fuzz targets, by name (`fuzz/fuzz_targets/<name>.rs`, `fuzz/corpus/<name>/`).
pub const TARGETS: [&str; 8] = ["mcap", "cdr", "pointcloud", "pickle", "ply", "params_yaml", "track", "align"];

/// Runs target `name` on `data`; `false` for an unknown name.
pub fn run(name: &str, data: &[u8]) -> bool {
    match name {
        "mcap" => mcap(data),
        "cdr" => cdr(data),
        "pointcloud" => pointcloud(data),
        "pickle" => pickle(data),
        "ply" => ply(data),
        "params_yaml" => params_yaml(data),
        "track" => track(data),
        "align" => align(data),
        _ => return false,
    }
    true
}

/// Reads `data` as an MCAP file to the end (through damage) and feeds every message of
/// an input type through the pairer, as the replay does (clouds are decoded there).
pub fn mcap(data: &[u8]) {
    let mut pairer = Pairer::new(8);
    for m in BagReader::with_record_limit(data, FUZZ_RECORD_LIMIT).in_log_time_order(16) {
        let Ok(m) = m else { continue };
        if m.is::<ObjectCloudArray>() {
            if let Ok(a) = m.decode::<ObjectCloudArray>() {
                let _ = pairer.push_clouds(a);
            }
        } else if m.is::<Detection3DArray>() {
            if let Ok(a) = m.decode::<Detection3DArray>() {
                let _ = parse_ground_truth(&a);
                let _ = pairer.push_detections(a);
            }
        } else if m.is::<CameraInfo>() {
            if let Ok(info) = m.decode::<CameraInfo>() {
                pairer.push_camera_info(&info);
            }
        }
    }
    let _ = pairer.finish();
}

/// Decodes `data` (encapsulation header + CDR) as every input message type, and runs
/// what the replay and the node run on each result: clouds, detections and ground
/// truth parsed, a camera_info, clouds and detections of one stamp paired.
pub fn cdr(data: &[u8]) {
    let mut pairer = Pairer::new(8);
    if let Ok(info) = from_cdr::<CameraInfo>(data) {
        pairer.push_camera_info(&info);
    }
    if let Ok(a) = from_cdr::<ObjectCloudArray>(data) {
        for c in &a.clouds {
            let _ = decode_xyz(&c.cloud);
        }
        let _ = pairer.push_clouds(a);
    }
    if let Ok(a) = from_cdr::<Detection3DArray>(data) {
        for d in &a.detections {
            let _ = parse_detection(d);
        }
        let _ = parse_ground_truth(&a);
        let _ = pairer.push_detections(a);
    }
    let _ = from_cdr::<PointCloud2>(data);
    let _ = pairer.finish();
}

/// Decodes `data` as a PointCloud2 and its points.
pub fn pointcloud(data: &[u8]) {
    if let Ok(c) = from_cdr::<PointCloud2>(data) {
        let n = point_count(&c);
        let p = decode_xyz(&c);
        assert_eq!(n.ok(), p.as_ref().ok().map(|p| p.len()), "point_count disagrees with decode_xyz");
    }
}

/// Parses `data` as a pickle (the REAL275 / CATRE result files).
pub fn pickle(data: &[u8]) {
    let _ = crate::real275::pickle::from_slice(data);
}

/// Parses `data` as a PLY file (category priors, instance models).
pub fn ply(data: &[u8]) {
    let _ = crate::geometry::ply::parse_vertices(data);
}

/// Parses `data` as a ROS 2 parameter file and as a rosbag2 `metadata.yaml`.
pub fn params_yaml(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = crate::ros::yaml::parse(text);
        let _ = relative_file_paths(text);
    }
}

/// Points per cloud the `track` target reads at most: the tracker's own bounds (a track
/// keeps 512 points, the current cloud is strided to 256) make larger clouds cost the same.
const TRACK_FUZZ_POINTS: usize = 1024;

/// Reads `data` as up to 8 objects' (previous, current) clouds, each cloud a little-endian
/// u16 point count then that many f32 (x, y, z) (cut short where the data ends), and runs
/// the tracker's alignment ([`crate::track::motion::scene_motions`]) on them: every motion
/// it returns must be finite.
pub fn track(data: &[u8]) {
    use crate::track::motion::{scene_motions, Carry, CloudPair, KEPT_POINTS};
    use nalgebra::Point3;
    fn cloud(rest: &mut &[u8]) -> Option<Vec<Point3<f32>>> {
        let (n, tail) = rest.split_first_chunk::<2>()?;
        let n = (u16::from_le_bytes(*n) as usize).min(TRACK_FUZZ_POINTS).min(tail.len() / 12);
        let points = tail[..n * 12]
            .chunks_exact(12)
            .map(|p| {
                let f = |i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
                Point3::new(f(0), f(4), f(8))
            })
            .collect();
        *rest = &tail[n * 12..];
        Some(points)
    }
    let mut rest = data;
    let mut clouds = Vec::new();
    while clouds.len() < 8 {
        let (Some(previous), Some(current)) = (cloud(&mut rest), cloud(&mut rest)) else { break };
        // A track keeps at most KEPT_POINTS of its previous cloud.
        clouds.push((crate::track::motion::strided(&previous, KEPT_POINTS), current));
    }
    let pairs: Vec<CloudPair> = clouds.iter().map(|(p, c)| (p.as_slice(), c.as_slice())).collect();
    for carry in scene_motions(&pairs).into_iter().flatten() {
        let motions = match carry {
            Carry::Scene { scene, own } => vec![scene, own],
            Carry::Own(own) => vec![own],
        };
        for m in motions {
            assert!(m.rotation.iter().chain(m.translation.iter()).all(|v| v.is_finite()), "a motion that is not finite: {m:?}");
        }
    }
}

/// Reads `data` as a category byte, nine little-endian f32 (rotation as roll, pitch, yaw;
/// translation; size) and an object cloud (f32 x, y, z to the end, at most
/// `TRACK_FUZZ_POINTS`), and runs the final alignment
/// ([`crate::refine::align::aligned_rotation`]) from that estimate with the shipped
/// prior and the category's settings (a mug's fits the taper), and, when the category
/// byte's high bit is set, the choice among the prior and the category's shipped instance
/// shapes ([`crate::refine::align::aligned_rotation_among`]): a rotation it returns must be
/// finite and proper, its statistics and fitted centre finite, its cost within 0..=1; and
/// the box grown to hold the same cloud ([`crate::refine::extent::Extent::contain`]) keeps
/// the rotation, and from a finite box with a positive size is finite and no smaller.
pub fn align(data: &[u8]) {
    use crate::geometry::Category;
    use crate::refine::align::{aligned_rotation, aligned_rotation_among, AlignConfig, AlignPrior, Alignment};
    use nalgebra::{Point3, Rotation3, Vector3};
    // Per category: the prior, then its instance shapes.
    static PRIORS: std::sync::OnceLock<Vec<Vec<AlignPrior>>> = std::sync::OnceLock::new();
    let priors = PRIORS.get_or_init(|| {
        let p = crate::priors::Priors::load_dir(&crate::priors::Priors::shipped_dir()).expect("the shipped priors");
        Category::ALL.iter().map(|c| AlignPrior::of_category(&p, *c, true).expect("a shipped prior")).collect()
    });
    let Some((&c, rest)) = data.split_first() else { return };
    if rest.len() < 36 {
        return;
    }
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64;
    let v: Vec<f64> = rest[..36].chunks_exact(4).map(f).collect();
    let rotation = Rotation3::from_euler_angles(v[0], v[1], v[2]).into_inner();
    if !rotation.iter().all(|x| x.is_finite()) {
        return;
    }
    let cloud: Vec<Point3<f32>> = rest[36..]
        .chunks_exact(12)
        .take(TRACK_FUZZ_POINTS)
        .map(|p| Point3::new(f(&p[0..4]) as f32, f(&p[4..8]) as f32, f(&p[8..12]) as f32))
        .collect();
    // The priors are in `Category::ALL`'s order.
    let k = (c & 0x7f) as usize % priors.len();
    let shapes = &priors[k];
    let (t, s) = (Vector3::new(v[3], v[4], v[5]), Vector3::new(v[6], v[7], v[8]));
    let check = |a: &Alignment| {
        let r = a.rotation;
        assert!(
            [a.turn_deg, a.shift_m, a.inliers_before, a.inliers_after].iter().chain(a.translation.iter()).all(|x| x.is_finite()),
            "a statistic that is not finite: {a:?}"
        );
        assert!((0.0..=1.0).contains(&a.cost), "a cost outside 0..=1: {a:?}");
        assert!(r.iter().all(|x| x.is_finite()), "a rotation that is not finite: {r}");
        assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-6 && r.determinant() > 0.0, "not a rotation: {r}");
    };
    let cfg = AlignConfig::of_category(Category::ALL[k]);
    if c & 0x80 == 0 {
        if let Some(a) = aligned_rotation(&cfg, &shapes[0], &cloud, &rotation, &t, &s) {
            check(&a);
        }
    } else {
        let refs: Vec<&AlignPrior> = shapes.iter().collect();
        if let Some((k, a)) = aligned_rotation_among(&cfg, &refs, 0.01, &cloud, &rotation, &t, &s) {
            assert!(k < refs.len(), "shape {k} of {}", refs.len());
            check(&a);
        }
    }
    // The box grown after the alignment: the same pose and cloud, settings from the flag byte.
    let extent = crate::refine::extent::Extent { quantile: [0.0, 0.01, 0.05, 0.25][(c & 3) as usize], gate: 1.0 + f64::from((c >> 2) & 7) / 3.5 };
    let pose = crate::geometry::PoseEstimate { rotation, translation: t, size: s };
    let grown = extent.contain(&cloud, &pose);
    assert_eq!(grown.rotation, pose.rotation, "the growth turned the box");
    if t.iter().chain(s.iter()).all(|x| x.is_finite()) && s.iter().all(|x| *x > 0.0) {
        assert!(grown.translation.iter().chain(grown.size.iter()).all(|x| x.is_finite()), "a grown box that is not finite: {grown:?}");
        assert!((0..3).all(|a| grown.size[a] >= pose.size[a]), "a box shrunk: {pose:?} → {grown:?}");
    }
}

