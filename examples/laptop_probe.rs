//! The laptop's translation per instance on a bag with ground truth, and what the final
//! alignment's fitted centre would do with lid-turned copies of the train laptops among
//! its shapes. For the analysis in docs/training.md, "Session 24".
//!
//! Per instance (recognised by its size in the model library): the share of detections
//! within 2 cm of the initial estimate, of the network's last step (step gains, no
//! alignment), of the fitted centre with the shipped shapes and with the lid-turned copies
//! added (`--lid-deg`, default −8,8,15), and of the network moved by the shipped centre
//! share towards each; then the median error of the network's size and the median signed
//! errors of the network's and the fitted centre's translation, in the laptop's axes (cm),
//! and how many clouds hold points of the table beside the base (the true box's bottom
//! plane outside its footprint).
//! A detection's own instance and its turned copies are left out of the shapes, as
//! `georef calibrate` leaves the instance out.
//!
//! ```sh
//! cargo run --release --example laptop_probe -- runs/val-test-near.mcap
//! ```
use anyhow::Context;
use georef::calibrate::{frames_with_truth, own_shape};
use georef::geometry::Category;
use georef::priors::Priors;
use georef::refine::align::{aligned_rotation_among, AlignConfig, AlignPrior};
use georef::refine::{load_network, PoseRefiner, RefineOptions};
use georef::synth::model::ModelLibrary;
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::path::Path;

mod probe;

use probe::median;

/// One detection: errors (cm) of the initial estimate, the network, the fitted centre and
/// the shipped share, each without and with the turned lids; signed errors (cm).
struct Row {
    within: [f64; 6],
    /// Points of the cloud within 1 cm of the true box's bottom plane and outside its
    /// footprint (the table under it, where the mask leaked), and all points.
    table: (usize, usize),
    size: Vector3<f64>,
    network: Vector3<f64>,
    centre: Vector3<f64>,
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let bag = args.next().context("usage: laptop_probe BAG [--lid-deg A,B,…]")?;
    let turns: Vec<f64> = match (args.next().as_deref(), args.next()) {
        (Some("--lid-deg"), Some(list)) => list.split(',').map(str::parse).collect::<Result<_, _>>()?,
        (None, _) => vec![-8.0, 8.0, 15.0],
        _ => anyhow::bail!("usage: laptop_probe BAG [--lid-deg A,B,…]"),
    };
    let laptop = Category::Laptop;
    let priors = Priors::load_dir(&Priors::shipped_dir())?;
    let (_, gains) = load_network(Path::new("config/models/georef.safetensors"), &candle_core::Device::Cpu).map_err(anyhow::Error::msg)?;
    let refiner = probe::unaligned_refiner(priors.clone())?;
    let library = ModelLibrary::load(&ModelLibrary::default_dir())?;
    let train = priors.shapes(laptop);
    // The shapes: the prior, each train laptop as shipped, then its turned copies, each
    // with the train laptop it came from.
    let mut shapes = vec![(None, false, AlignPrior::new(priors.get(laptop).context("a laptop prior")?))];
    for (k, shape) in train.iter().enumerate() {
        shapes.push((Some(k), false, AlignPrior::new(&shape.points)));
        let model = library.get(&shape.name).with_context(|| format!("{} in the model library", shape.name))?;
        for &deg in &turns {
            let turned = model.with_lid_turned(deg)?;
            let points = &turned.surfels.points;
            // As many points as the shipped shapes have, each axis over the new box's size.
            let stride = points.len().div_ceil(shape.points.len()).max(1);
            let size = turned.size.cast::<f32>();
            let unit: Vec<Vector3<f32>> = points.iter().step_by(stride).map(|p| p.component_div(&size)).collect();
            shapes.push((Some(k), true, AlignPrior::new(&unit)));
        }
    }
    let (frames, _) = frames_with_truth(Path::new(&bag))?;
    let cfg = AlignConfig::of_category(laptop);
    let margin = gains.align_shapes.get(&laptop).copied().unwrap_or(0.0);
    let share = gains.align_centre(laptop);
    let mut by: BTreeMap<String, Vec<Row>> = BTreeMap::new();
    for frame in &frames {
        let refined = refiner.refine_batch(&frame.camera, &frame.detections, &RefineOptions::default());
        for ((det, gt), net) in frame.detections.iter().zip(&frame.truth).zip(refined) {
            let Ok(net) = net else { continue };
            if net.category != laptop {
                continue;
            }
            let last = net.trajectory.last().context("a trajectory")?;
            let truth = &gt.estimate;
            let own = own_shape(train, &truth.size);
            let fit = |turned: bool| {
                let kept: Vec<&AlignPrior> =
                    shapes.iter().filter(|(k, t, _)| (k.is_none() || *k != own) && (turned || !t)).map(|(_, _, s)| s).collect();
                aligned_rotation_among(&cfg, &kept, margin, &det.points, &last.rotation, &last.translation, &last.size)
                    .map_or(last.translation, |(_, a)| a.translation)
            };
            let (centre, centre_turned) = (fit(false), fit(true));
            let moved = |c: Vector3<f64>| last.translation + (c - last.translation) * share;
            let err = |t: Vector3<f64>| (t - truth.translation).norm() * 100.0;
            let axes = |t: Vector3<f64>| truth.rotation.transpose() * (t - truth.translation) * 100.0;
            let name = library
                .models()
                .iter()
                .find(|m| m.category == laptop && (m.size - truth.size).iter().zip(m.size.iter()).all(|(d, s)| d.abs() <= 1e-3 * s))
                .map_or_else(|| "(unknown)".to_string(), |m| m.name.clone());
            let half = truth.size / 2.0;
            let table = det
                .points
                .iter()
                .map(|p| truth.rotation.transpose() * (p.coords.cast::<f64>() - truth.translation))
                .filter(|o| (o.y + half.y).abs() < 0.01 && (o.x.abs() > half.x + 0.005 || o.z.abs() > half.z + 0.005))
                .count();
            by.entry(name).or_default().push(Row {
                table: (table, det.points.len()),
                within: [
                    err(net.trajectory[0].translation),
                    err(last.translation),
                    err(centre),
                    err(centre_turned),
                    err(moved(centre)),
                    err(moved(centre_turned)),
                ],
                size: (last.size - truth.size) * 100.0,
                network: axes(last.translation),
                centre: axes(centre),
            });
        }
    }
    println!("{bag}: laptops within 2 cm, %; lid turns {turns:?}; median errors in the laptop's axes x / y / z, cm");
    println!("| instance | n | initial | network | fitted centre | with turned lids | shipped share ({share}) | with turned lids | network size | network | fitted centre | table beside the base |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---|---|---|---|");
    let mut all: Vec<&Row> = Vec::new();
    let pct = |rows: &[&Row], k: usize| 100.0 * rows.iter().filter(|r| r.within[k] < 2.0).count() as f64 / rows.len().max(1) as f64;
    let axes = |rows: &[&Row], f: &dyn Fn(&Row) -> Vector3<f64>| {
        (0..3).map(|a| format!("{:+.2}", median(rows.iter().map(|r| f(r)[a]).collect()))).collect::<Vec<_>>().join(" / ")
    };
    // The share of detections with at least 20 points of the table, and the median share
    // of a cloud's points that are.
    let table = |rows: &[&Row]| {
        let with = rows.iter().filter(|r| r.table.0 >= 20).count();
        let share = median(rows.iter().map(|r| 100.0 * r.table.0 as f64 / r.table.1.max(1) as f64).collect());
        format!("{:.0} % of detections; {share:.1} % of points", 100.0 * with as f64 / rows.len().max(1) as f64)
    };
    let line = |name: &str, rows: &[&Row]| {
        let cols: Vec<String> = (0..6).map(|k| format!("{:.1}", pct(rows, k))).collect();
        println!(
            "| {name} | {} | {} | {} | {} | {} | {} |",
            rows.len(),
            cols.join(" | "),
            axes(rows, &|r| r.size),
            axes(rows, &|r| r.network),
            axes(rows, &|r| r.centre),
            table(rows)
        );
    };
    for (name, rows) in &by {
        let rows: Vec<&Row> = rows.iter().collect();
        line(name, &rows);
        all.extend(rows);
    }
    line("all", &all);
    Ok(())
}
