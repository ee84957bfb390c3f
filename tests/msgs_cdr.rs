//! Decoding bytes off the wire or out of a file never panics or allocates without
//! bound, whatever they hold: truncations, bit flips and random payloads of every type
//! are errors (or, by chance, values), and valid payloads round-trip.

use georef::msgs::diagnostic_msgs::DiagnosticArray;
use georef::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray, RefinementStatus};
use georef::msgs::pointcloud::{decode_xyz, encode_xyz};
use georef::msgs::sensor_msgs::{CameraInfo, PointCloud2};
use georef::msgs::std_msgs::Header;
use georef::msgs::vision_msgs::Detection3DArray;
use georef::msgs::visualization_msgs::MarkerArray;
use georef::msgs::{from_cdr, to_cdr, RosMessage};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn hammer<M: RosMessage + PartialEq>(valid: &M, rng: &mut ChaCha8Rng) {
    let bytes = to_cdr(valid).unwrap();
    assert_eq!(&from_cdr::<M>(&bytes).unwrap(), valid, "{}", M::ros_name());
    for cut in 0..bytes.len() {
        // A truncated payload is an error (or, cut in trailing padding, a value): no panic.
        let _ = from_cdr::<M>(&bytes[..cut]);
    }
    for _ in 0..300 {
        let mut bad = bytes.clone();
        for _ in 0..rng.random_range(1..4) {
            let i = rng.random_range(4..bad.len());
            bad[i] = rng.random();
        }
        if let Ok(m) = from_cdr::<M>(&bad) {
            // Whatever decoded re-encodes.
            to_cdr(&m).unwrap();
        }
    }
    for _ in 0..300 {
        let len = rng.random_range(0..256);
        let mut junk: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        if junk.len() >= 2 {
            junk[0] = 0;
            junk[1] = 1;
        }
        let _ = from_cdr::<M>(&junk);
    }
    // A sequence length of 2^32-1 with nothing behind it is an error, not an allocation.
    let mut huge = bytes[..4].to_vec();
    huge.extend_from_slice(&[0xff; 64]);
    assert!(from_cdr::<M>(&huge).is_err() || M::ros_name().contains("Time"));
}

#[test]
fn every_message_type_survives_garbage() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let h = Header {
        stamp: georef::msgs::builtin_interfaces::Time { sec: 3, nanosec: 4 },
        frame_id: "cam".into(),
    };
    let cloud = encode_xyz(
        h.clone(),
        &[
            Point3::new(0.1f32, 0.2, 0.3),
            Point3::new(-1.0, 2.0, f32::NAN),
        ],
    );
    hammer(&cloud, &mut rng);
    hammer(
        &ObjectCloudArray {
            header: h.clone(),
            clouds: vec![ObjectCloud {
                id: "a".into(),
                cloud: cloud.clone(),
            }],
        },
        &mut rng,
    );
    let est = georef::geometry::PoseEstimate {
        rotation: nalgebra::Matrix3::identity(),
        translation: nalgebra::Vector3::new(0.0, 0.1, 0.9),
        size: nalgebra::Vector3::new(0.1, 0.1, 0.2),
    };
    hammer(
        &Detection3DArray {
            header: h.clone(),
            detections: vec![georef::frame::detection_message(&h, "a", "mug", &est, 0.5)],
        },
        &mut rng,
    );
    hammer(
        &CameraInfo::from_camera(h.clone(), &georef::geometry::Camera::REAL275),
        &mut rng,
    );
    hammer(
        &RefinementStatus {
            header: h.clone(),
            id: "a".into(),
            rotation_change_deg: vec![1.0],
            ..Default::default()
        },
        &mut rng,
    );
    hammer(
        &MarkerArray {
            markers: vec![Default::default()],
        },
        &mut rng,
    );
    hammer(
        &DiagnosticArray {
            header: h,
            status: vec![Default::default()],
        },
        &mut rng,
    );
}

#[test]
fn decoded_garbage_clouds_are_validated_not_trusted() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let cloud = encode_xyz(Header::default(), &vec![Point3::new(0.5f32, 0.5, 0.5); 50]);
    let bytes = to_cdr(&cloud).unwrap();
    let mut decoded = 0;
    for _ in 0..2000 {
        let mut bad = bytes.clone();
        let i = rng.random_range(4..80.min(bad.len()));
        bad[i] = rng.random();
        if let Ok(c) = from_cdr::<PointCloud2>(&bad) {
            decoded += 1;
            // Any layout the header now claims is checked against the data.
            if let Ok(points) = decode_xyz(&c) {
                assert!(points.len() as u64 <= c.data.len() as u64);
            }
        }
    }
    assert!(decoded > 0);
}
