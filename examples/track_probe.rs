//! How well the tracker's motion carry (`track::motion`) moves a pose between two frames,
//! against the ground truth's own motion, per category: the error at the object's true
//! centre (mm) and of the rotation (degrees) for one object's own alignment and for the
//! scene's shared one (`scene_motions`), over every consecutive pair of frames in which
//! an object has a cloud and ground truth. docs/training.md, "Session 17", uses it.
//!
//! ```sh
//! georef synth --split test --sequence robot-arm --sequences 4 --frames 90 --detect-every 20 --seed 22 --max-points 500 --out /tmp/long.mcap
//! cargo run --release --example track_probe -- /tmp/long.mcap
//! ```

use anyhow::Context;
use georef::bag::BagInput;
use georef::frame::{parse_ground_truth, GroundTruthObject, TOPIC_GROUND_TRUTH, TOPIC_OBJECT_CLOUDS};
use georef::msgs::georef_msgs::ObjectCloudArray;
use georef::msgs::pointcloud::decode_xyz;
use georef::msgs::vision_msgs::Detection3DArray;
use georef::track::motion::{scene_motions, strided, Carry, CloudPair, Motion, KEPT_POINTS};
use nalgebra::Point3;
use std::collections::{BTreeMap, HashMap};

/// (stamp in ns, id) → that frame's cloud of the object.
type Clouds = BTreeMap<u64, Vec<(String, Vec<Point3<f32>>)>>;

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Centre (mm) and rotation (degrees) errors of `m` carrying `before` against the truth
/// `after`.
fn carry_error(m: &Motion, before: &GroundTruthObject, after: &GroundTruthObject) -> (f64, f64) {
    let (b, a) = (&before.estimate, &after.estimate);
    let centre = (m.rotation * b.translation + m.translation - a.translation).norm() * 1000.0;
    let r = a.rotation.transpose() * m.rotation * b.rotation;
    let deg = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    (centre, deg)
}

fn main() -> anyhow::Result<()> {
    let path = std::env::args().nth(1).context("usage: track_probe BAG")?;
    let mut clouds: Clouds = BTreeMap::new();
    let mut truth: HashMap<(u64, String), GroundTruthObject> = HashMap::new();
    for msg in BagInput::open(std::path::Path::new(&path))?.messages() {
        let msg = msg.map_err(|d| anyhow::anyhow!("damaged bag: {d}"))?;
        match msg.topic() {
            TOPIC_OBJECT_CLOUDS => {
                let a: ObjectCloudArray = msg.decode()?;
                let frame = a.clouds.iter().filter_map(|c| Some((c.id.clone(), decode_xyz(&c.cloud).ok()?))).collect();
                clouds.insert(a.header.stamp.as_nanos(), frame);
            }
            TOPIC_GROUND_TRUTH => {
                let g: Detection3DArray = msg.decode()?;
                for o in parse_ground_truth(&g).0 {
                    truth.insert((g.header.stamp.as_nanos(), o.id.clone()), o);
                }
            }
            _ => {}
        }
    }
    // category → (own centre, own rotation, scene centre, scene rotation, objects the scene explained / all)
    let mut stats: BTreeMap<String, [Vec<f64>; 4]> = BTreeMap::new();
    let mut explained: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    let stamps: Vec<u64> = clouds.keys().copied().collect();
    for w in stamps.windows(2) {
        let (before, after) = (&clouds[&w[0]], &clouds[&w[1]]);
        let mut ids = Vec::new();
        let mut pairs = Vec::new();
        for (id, cur) in after {
            let Some((_, prev)) = before.iter().find(|(i, _)| i == id) else { continue };
            let (Some(gb), Some(ga)) = (truth.get(&(w[0], id.clone())), truth.get(&(w[1], id.clone()))) else { continue };
            ids.push((gb, ga));
            pairs.push((strided(prev, KEPT_POINTS), cur.as_slice()));
        }
        let refs: Vec<CloudPair> = pairs.iter().map(|(p, c)| (p.as_slice(), *c)).collect();
        for ((gb, ga), carry) in ids.iter().zip(scene_motions(&refs)) {
            let s = stats.entry(ga.class.clone()).or_default();
            let e = explained.entry(ga.class.clone()).or_default();
            e.1 += 1;
            let Some(carry) = carry else { continue };
            let (own, scene) = match carry {
                Carry::Scene { scene, own } => {
                    e.0 += 1;
                    (own, Some(scene))
                }
                Carry::Own(own) => (own, None),
            };
            let (c, r) = carry_error(&own, gb, ga);
            s[0].push(c);
            s[1].push(r);
            if let Some(scene) = scene {
                let (c, r) = carry_error(&scene, gb, ga);
                s[2].push(c);
                s[3].push(r);
            }
        }
    }
    println!("| class | pairs | scene-explained | own: centre mm p50 / p90 | own: rotation ° p50 / p90 | scene: centre mm p50 / p90 | scene: rotation ° p50 / p90 |");
    println!("|---|---:|---:|---|---|---|---|");
    for (class, s) in &mut stats {
        let (n_ex, n) = explained[class];
        let cell = |v: &mut Vec<f64>, d: usize| format!("{:.*} / {:.*}", d, percentile(v, 0.5), d, percentile(v, 0.9));
        let [a, b, c, d] = s;
        println!("| {class} | {n} | {n_ex} | {} | {} | {} | {} |", cell(a, 1), cell(b, 2), cell(c, 1), cell(d, 2));
    }
    Ok(())
}
