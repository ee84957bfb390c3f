//! What tracking adds to a tracked cloud's network step: the alignment of each id's
//! previous cloud onto its current one and of the scene's shared motion
//! (`track::motion::scene_motions`), on two consecutive clouds of every object in the
//! first frames of `bags/sequence.mcap`.

use criterion::{criterion_group, criterion_main, Criterion};
use georef::bag::BagReader;
use georef::frame::TOPIC_OBJECT_CLOUDS;
use georef::msgs::georef_msgs::ObjectCloudArray;
use georef::msgs::pointcloud::decode_xyz;
use georef::track::motion::{scene_motions, strided, CloudPair, KEPT_POINTS};
use nalgebra::Point3;
use std::collections::HashMap;

/// One object's cloud in two consecutive frames: (previous, current).
type OwnedPair = (Vec<Point3<f32>>, Vec<Point3<f32>>);

/// The cloud pairs of the first two frames, by id.
fn pairs() -> Vec<OwnedPair> {
    let bag = concat!(env!("CARGO_MANIFEST_DIR"), "/bags/sequence.mcap");
    let mut frames: Vec<HashMap<String, Vec<Point3<f32>>>> = Vec::new();
    for msg in BagReader::open(bag).expect("bags/sequence.mcap") {
        let msg = msg.expect("a readable bag");
        if msg.topic() != TOPIC_OBJECT_CLOUDS {
            continue;
        }
        let clouds: ObjectCloudArray = msg.decode().expect("object clouds");
        frames.push(clouds.clouds.iter().map(|c| (c.id.clone(), decode_xyz(&c.cloud).expect("xyz"))).collect());
        if frames.len() == 2 {
            break;
        }
    }
    frames[0]
        .iter()
        .filter_map(|(id, prev)| frames[1].get(id).map(|cur| (strided(prev, KEPT_POINTS), cur.clone())))
        .collect()
}

fn bench(c: &mut Criterion) {
    let pairs = pairs();
    assert!(!pairs.is_empty());
    let refs: Vec<CloudPair> = pairs.iter().map(|(p, q)| (p.as_slice(), q.as_slice())).collect();
    c.bench_function(&format!("scene_motions, {} objects of one frame", pairs.len()), |b| {
        b.iter(|| scene_motions(&refs).iter().filter(|m| m.is_some()).count())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
