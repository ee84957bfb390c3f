//! Bags we write are read back by us and, independently, by the official Python MCAP
//! readers; the standard schemas match ROS 2 Jazzy's; damaged bags degrade cleanly.

mod bag_support;

use georef::bag::{BagReader, BagWriter, Durability, Qos};
use georef::msgs::builtin_interfaces::{Duration, Time};
use georef::msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use georef::msgs::geometry_msgs::{Point, Pose, PoseWithCovariance, Quaternion, Vector3};
use georef::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray, RefinementStatus};
use georef::msgs::pointcloud::{decode_xyz, encode_xyz, encode_xyz_with, EncodeLayout};
use georef::msgs::sensor_msgs::{CameraInfo, PointCloud2, PointField, RegionOfInterest};
use georef::msgs::std_msgs::{ColorRGBA, Header};
use georef::msgs::vision_msgs::{
    BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose,
};
use georef::msgs::visualization_msgs::{Marker, MarkerArray, MeshFile, UVCoordinate};
use georef::msgs::RosMessage;
use nalgebra::Point3;
use serde_json::json;

fn header(i: u32) -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_000 + i as i32,
            nanosec: 123_456_789 + i,
        },
        frame_id: format!("cam_{i}"),
    }
}

fn pose(i: f64) -> Pose {
    let n = (1.0f64 + 4.0 * i * i + 9.0 * i * i + 0.25).sqrt();
    Pose {
        position: Point {
            x: 0.1 * i,
            y: -0.2 * i,
            z: 0.7 + i,
        },
        orientation: Quaternion {
            x: 0.5 / n,
            y: 2.0 * i / n,
            z: -3.0 * i / n,
            w: 1.0 / n,
        },
    }
}

fn cloud(i: u32, float64: bool) -> PointCloud2 {
    let pts: Vec<Point3<f32>> = (0..(4 + i))
        .map(|k| Point3::new(k as f32 * 0.01, 0.5 - k as f32 * 0.02, 0.8 + i as f32 * 0.1))
        .collect();
    if float64 {
        encode_xyz_with(
            header(i),
            &pts,
            &EncodeLayout {
                datatype: PointField::FLOAT64,
                offsets: [16, 0, 8],
                point_step: 32,
                ..Default::default()
            },
        )
        .unwrap()
    } else {
        encode_xyz(header(i), &pts)
    }
}

fn detection(i: u32) -> Detection3D {
    let mut covariance = [0.0; 36];
    for (k, c) in covariance.iter_mut().enumerate() {
        *c = k as f64 * 0.5 + i as f64;
    }
    Detection3D {
        header: header(i),
        results: vec![ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis {
                class_id: "mug".into(),
                score: 0.25 + i as f64 * 0.1,
            },
            pose: PoseWithCovariance {
                pose: pose(i as f64),
                covariance,
            },
        }],
        bbox: BoundingBox3D {
            center: pose(i as f64 + 0.5),
            size: Vector3 {
                x: 0.1,
                y: 0.2,
                z: 0.3 + i as f64,
            },
        },
        id: format!("scene_1/0000/{i}"),
    }
}

/// Writes one message of every type (and two of some), returns what the Python side
/// must decode.
fn write_sample_bag(path: &std::path::Path) -> Vec<serde_json::Value> {
    let mut w = BagWriter::create(path).unwrap();
    let mut expected = Vec::new();
    macro_rules! put {
        ($topic:expr, $t:expr, $msg:expr) => {{
            let msg = $msg;
            w.write($topic, $t, &msg).unwrap();
            expected.push(json!({"topic": $topic, "log_time": $t, "schema": type_name(&msg), "value": serde_json::to_value(&msg).unwrap()}));
        }};
    }
    w.add_topic::<CameraInfo>(
        "/camera/camera_info",
        &Qos {
            durability: Durability::TransientLocal,
            depth: 1,
            ..Qos::default()
        },
    )
    .unwrap();
    w.add_topic::<ObjectCloudArray>("/georef/object_clouds", &Qos::SENSOR_DATA)
        .unwrap();
    let mut info = CameraInfo::from_camera(header(0), &georef::geometry::Camera::REAL275);
    info.roi = RegionOfInterest {
        x_offset: 3,
        y_offset: 4,
        height: 5,
        width: 6,
        do_rectify: true,
    };
    info.binning_x = 2;
    info.d = vec![0.1, -0.2, 0.001, 0.002, 0.05];
    put!("/camera/camera_info", 10, info);
    put!(
        "/georef/object_clouds",
        20,
        ObjectCloudArray {
            header: header(1),
            clouds: vec![
                ObjectCloud {
                    id: "scene_1/0000/0".into(),
                    cloud: cloud(1, false)
                },
                ObjectCloud {
                    id: "scene_1/0000/1".into(),
                    cloud: cloud(2, true)
                },
            ],
        }
    );
    put!(
        "/georef/detections",
        30,
        Detection3DArray {
            header: header(1),
            detections: vec![detection(0), detection(1)]
        }
    );
    put!("/georef/raw_cloud", 35, cloud(3, true));
    put!(
        "/georef/status",
        40,
        RefinementStatus {
            header: header(1),
            id: "scene_1/0000/0".into(),
            class_id: "mug".into(),
            code: 0,
            reason: String::new(),
            iterations: 2,
            rotation_change_deg: vec![3.5, 0.25],
            translation_change_m: vec![0.01, 0.002],
            elapsed: Duration {
                sec: 0,
                nanosec: 42_000_000
            },
            init_source: georef::msgs::georef_msgs::SOURCE_TRACK,
            frames_since_detection: 3,
            fit_inlier_fraction: 0.75,
            fit_mean_distance_m: 0.004,
        }
    );
    put!(
        "/georef/markers",
        50,
        MarkerArray {
            markers: vec![Marker {
                header: header(1),
                ns: "refined".into(),
                id: 7,
                type_: Marker::LINE_LIST,
                action: Marker::ADD,
                pose: pose(0.0),
                scale: Vector3 {
                    x: 0.005,
                    y: 0.0,
                    z: 0.0
                },
                color: ColorRGBA {
                    r: 0.1,
                    g: 0.9,
                    b: 0.2,
                    a: 1.0
                },
                lifetime: Duration { sec: 1, nanosec: 5 },
                frame_locked: true,
                points: vec![
                    Point {
                        x: 1.0,
                        y: 2.0,
                        z: 3.0
                    },
                    Point {
                        x: -1.0,
                        y: 0.5,
                        z: 0.25
                    }
                ],
                colors: vec![ColorRGBA {
                    r: 1.0,
                    g: 0.0,
                    b: 0.0,
                    a: 0.5
                }],
                texture_resource: "package://tex.png".into(),
                texture: georef::msgs::sensor_msgs::CompressedImage {
                    header: header(2),
                    format: "png".into(),
                    data: vec![1, 2, 3]
                },
                uv_coordinates: vec![UVCoordinate { u: 0.25, v: 0.75 }],
                text: "mug".into(),
                mesh_resource: "file:///m.dae".into(),
                mesh_file: MeshFile {
                    filename: "m.stl".into(),
                    data: vec![9, 8]
                },
                mesh_use_embedded_materials: true,
            }],
        }
    );
    put!(
        "/diagnostics",
        60,
        DiagnosticArray {
            header: header(3),
            status: vec![DiagnosticStatus {
                level: DiagnosticStatus::WARN,
                name: "georef_refiner: refinement".into(),
                message: "slow".into(),
                hardware_id: "cpu".into(),
                values: vec![KeyValue {
                    key: "rate".into(),
                    value: "9.5".into()
                }],
            }],
        }
    );
    put!(
        "/georef/detections",
        70,
        Detection3DArray {
            header: header(4),
            detections: vec![]
        }
    );
    w.finish().unwrap();
    expected
}

fn type_name<M: RosMessage>(_: &M) -> String {
    M::ros_name()
}

#[test]
fn bag_decodes_in_python_and_matches_jazzy() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("sample.mcap");
    let expected = write_sample_bag(&bag);
    let json_path = dir.path().join("expected.json");
    std::fs::write(&json_path, serde_json::to_string(&expected).unwrap()).unwrap();
    let out = bag_support::run_python(
        "bag_check.py",
        &[&bag, &json_path, std::path::Path::new("--jazzy-schemas")],
    );
    assert!(out.contains("8 messages"), "{out}");
    // All standard types except vision_msgs are in the Jazzy store; each counts once per
    // schema it appears in, so this only guards against checking nothing.
    let n: usize = out
        .split(", ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    assert!(n >= 20, "{out}");
}

#[test]
fn bag_reads_back_typed_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("sample.mcap");
    let expected = write_sample_bag(&bag);
    let msgs: Vec<_> = BagReader::open(&bag)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(msgs.len(), expected.len());
    let times: Vec<u64> = msgs.iter().map(|m| m.log_time()).collect();
    assert_eq!(times, vec![10, 20, 30, 35, 40, 50, 60, 70]);
    let clouds: ObjectCloudArray = msgs[1].decode().unwrap();
    assert_eq!(serde_json::to_value(&clouds).unwrap(), expected[1]["value"]);
    assert_eq!(
        decode_xyz(&clouds.clouds[1].cloud).unwrap(),
        decode_xyz(&cloud(2, false)).unwrap()
    );
    let qos = Qos::parse_rosbag2_yaml(&msgs[0].metadata()["offered_qos_profiles"]);
    assert_eq!(qos[0].durability, Durability::TransientLocal);
    // Asking for the wrong type is an error naming both, not garbage.
    let e = msgs[1]
        .decode::<Detection3DArray>()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("georef_msgs/msg/ObjectCloudArray")
            && e.contains("vision_msgs/msg/Detection3DArray"),
        "{e}"
    );
}

#[test]
fn copy_preserves_channels_and_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    write_sample_bag(&a);
    let mut w = BagWriter::create(&b).unwrap();
    // Typed writes before and after the copies: the id spaces must not collide.
    w.write("/extra", 0, &header(9)).unwrap();
    for m in BagReader::open(&a).unwrap() {
        w.copy(&m.unwrap()).unwrap();
    }
    w.write("/extra", 99, &header(10)).unwrap();
    w.write("/georef/raw_cloud", 100, &cloud(1, false)).unwrap();
    assert!(
        w.write("/georef/raw_cloud", 101, &header(1)).is_err(),
        "one topic, one type"
    );
    w.finish().unwrap();
    let ra: Vec<_> = BagReader::open(&a).unwrap().map(Result::unwrap).collect();
    let rb: Vec<_> = BagReader::open(&b).unwrap().map(Result::unwrap).collect();
    assert_eq!(rb.len(), ra.len() + 3);
    assert_eq!(rb[0].decode::<Header>().unwrap(), header(9));
    assert_eq!(rb[rb.len() - 2].decode::<Header>().unwrap(), header(10));
    let rb = &rb[1..rb.len() - 2];
    for (x, y) in ra.iter().zip(rb) {
        assert_eq!(
            (x.topic(), x.schema_name(), x.log_time(), x.data()),
            (y.topic(), y.schema_name(), y.log_time(), y.data())
        );
        assert_eq!(x.metadata(), y.metadata());
    }
}

#[test]
fn truncated_and_corrupt_bags_yield_what_precedes_the_damage() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("many.mcap");
    let mut w = BagWriter::create(&bag).unwrap();
    // Enough data for several chunks, so truncation lands after complete ones.
    for i in 0..400u32 {
        w.write("/georef/raw_cloud", i as u64, &cloud(i % 50 + 200, false))
            .unwrap();
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&bag).unwrap();
    let full = BagReader::new(&bytes[..]).count();
    assert_eq!(full, 400);
    let mut saw_partial = false;
    for cut in [
        0,
        7,
        100,
        bytes.len() / 3,
        bytes.len() / 2,
        bytes.len() - 10,
    ] {
        let results: Vec<_> = BagReader::new(&bytes[..cut]).collect();
        let ok = results.iter().take_while(|r| r.is_ok()).count();
        assert_eq!(
            results.len(),
            ok + 1,
            "cut {cut}: exactly one error, at the end"
        );
        assert!(results.last().unwrap().is_err());
        for (i, r) in results[..ok].iter().enumerate() {
            let m = r.as_ref().unwrap();
            assert_eq!(m.log_time(), i as u64);
            m.decode::<PointCloud2>().unwrap();
        }
        saw_partial |= ok > 0 && ok < 400;
    }
    assert!(saw_partial, "some cut must keep the messages before it");
    // Flipped bytes inside the data: an error or messages, never a panic.
    for pos in (8..bytes.len()).step_by(bytes.len() / 37) {
        let mut bad = bytes.clone();
        bad[pos] ^= 0x5a;
        for m in BagReader::new(&bad[..]).flatten() {
            let _ = m.decode::<PointCloud2>();
        }
    }
    // A length field claiming far more than the limit fails without allocating it.
    let results: Vec<_> = BagReader::with_record_limit(&bytes[..], 64).collect();
    assert!(results.last().unwrap().is_err());
}

#[test]
fn reorders_by_log_time_within_a_window() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("shuffled.mcap");
    let mut w = BagWriter::create(&bag).unwrap();
    let times = [5u64, 3, 4, 1, 2, 9, 7, 8, 6, 6];
    for (i, t) in times.iter().enumerate() {
        w.write("/t", *t, &header(i as u32)).unwrap();
    }
    w.finish().unwrap();
    let got: Vec<(u64, u32)> = BagReader::open(&bag)
        .unwrap()
        .in_log_time_order(4)
        .map(|m| {
            let m = m.unwrap();
            (
                m.log_time(),
                m.decode::<Header>().unwrap().stamp.nanosec - 123_456_789,
            )
        })
        .collect();
    // Equal times keep file order (messages 8 and 9 both at 6).
    assert_eq!(
        got,
        vec![
            (1, 3),
            (2, 4),
            (3, 1),
            (4, 2),
            (5, 0),
            (6, 8),
            (6, 9),
            (7, 6),
            (8, 7),
            (9, 5)
        ]
    );
    // A truncated file: the messages before the damage, in order, then the error.
    let bytes = std::fs::read(&bag).unwrap();
    let r: Vec<_> = BagReader::new(&bytes[..bytes.len() - 40])
        .in_log_time_order(4)
        .collect();
    assert!(r.last().unwrap().is_err());
    assert!(r[..r.len() - 1].iter().all(|m| m.is_ok()));
}
