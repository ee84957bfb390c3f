//! The final alignment ([`georef::refine::align`]) of each camera, laptop and mug of a bag
//! with ground truth, fitted to the category's prior and to each REAL275 instance model of
//! the category, train and test: one line per detection and shape (tab-separated) with the
//! fit's rotation error, its cost (what chooses among shapes) and the truth's size (which
//! names the instance), for the analysis in docs/training.md, "Session 20"; then the
//! error at shares of the turn, the translation errors of the network and of the fitted
//! centre, and the errors at a grid of swing and twist shares (swing 0, ½, ¾, 1, each with
//! twist 0, ½, ¾, 1; "Session 21"); then the initial estimate's error, and the error and
//! cost of the same fit started from the initial rotation instead of the network's
//! ("Session 22"). The test
//! instances are there to measure how well the cost tells the right shape; the refiner
//! only ever holds the train instances.
//!
//! ```sh
//! cargo run --release --example shapes_probe -- runs/val-test-s16.mcap > /tmp/shapes.tsv
//! ```
use anyhow::Context;
use georef::calibrate::frames_with_truth;
use georef::eval::rotation_error_deg;
use georef::geometry::Category;
use georef::priors::Priors;
use georef::refine::align::{aligned_rotation, applied_rotation, AlignConfig, AlignPrior};
use georef::refine::{PoseRefiner, RefineOptions};
use georef::synth::ModelLibrary;
use nalgebra::{Rotation3, Vector3};
use std::collections::BTreeMap;
use std::path::Path;

mod probe;

fn main() -> anyhow::Result<()> {
    let bag = std::env::args().nth(1).context("usage: shapes_probe BAG")?;
    let priors = Priors::load_dir(&Priors::shipped_dir())?;
    let library = ModelLibrary::load(&ModelLibrary::default_dir())?;
    let cats = [Category::Camera, Category::Mug, Category::Laptop];
    let mut bank: BTreeMap<Category, Vec<(String, AlignPrior)>> = BTreeMap::new();
    for c in cats {
        let mut v = vec![("prior".to_string(), AlignPrior::new(priors.get(c).context("prior")?))];
        for m in library.models().iter().filter(|m| m.category == c) {
            let s = m.size.cast::<f32>();
            let pts: Vec<Vector3<f32>> = m.surfels.points.iter().map(|p| p.component_div(&s)).collect();
            v.push((format!("{}:{}", m.split, m.name), AlignPrior::new(&pts)));
        }
        bank.insert(c, v);
    }
    let refiner = probe::unaligned_refiner(priors)?;
    let (frames, _) = frames_with_truth(Path::new(&bag))?;
    let options = RefineOptions::default();
    // The defaults, changed by the environment (`probe::from_env`): a mug's shipped fit is
    // `VISIBILITY=1 TAPER=1 POINTS=1024 ITERATIONS=40 DECAY=0.95`.
    let cfg = probe::from_env(AlignConfig::default())?;
    println!("id\tcategory\tsym\tnet\ttemplate\terr\tcost\tin_after\tturn\tgt_size\tin_before\terr_25\terr_50\terr_75\tt_net_cm\tt_fit_cm\tswing_twist\tinit\terr_from_init\tcost_from_init");
    for frame in &frames {
        let nets = refiner.refine_batch(&frame.camera, &frame.detections, &options);
        for ((det, gt), net) in frame.detections.iter().zip(&frame.truth).zip(nets) {
            let Ok(net) = net else { continue };
            let c = net.category;
            let Some(templates) = bank.get(&c) else { continue };
            let sym = c == Category::Mug && gt.handle_visible == Some(false);
            let last = net.trajectory.last().context("a trajectory")?;
            let err = |r: &nalgebra::Matrix3<f64>| rotation_error_deg(r, &gt.estimate.rotation, sym);
            for (name, t) in templates {
                let a = aligned_rotation(&cfg, t, &det.points, &last.rotation, &last.translation, &last.size);
                match a {
                    Some(a) => {
                        let share = |s: f64| err(&applied_rotation(c, &last.rotation, &a.rotation, s));
                        // The turn in the object's frame as swing (tilting y) · twist (about y).
                        let turn = last.rotation.transpose() * a.rotation;
                        let swing = Rotation3::rotation_between(&Vector3::y(), &(turn * Vector3::y())).unwrap_or_else(Rotation3::identity);
                        let twist = Rotation3::from_matrix_unchecked(swing.inverse().into_inner() * turn);
                        let split = |s: f64, t: f64| err(&(last.rotation * swing.powf(s).into_inner() * twist.powf(t).into_inner()));
                        let t_err = |t: &Vector3<f64>| (t - gt.estimate.translation).norm() * 100.0;
                        print!(
                            "{}\t{c}\t{}\t{:.3}\t{name}\t{:.3}\t{:.5}\t{:.4}\t{:.2}\t{:.5},{:.5},{:.5}\t{:.4}\t{:.3}\t{:.3}\t{:.3}\t{:.3}\t{:.3}",
                            det.id, sym as u8, err(&last.rotation), err(&a.rotation), a.cost, a.inliers_after, a.turn_deg,
                            gt.estimate.size.x, gt.estimate.size.y, gt.estimate.size.z, a.inliers_before,
                            share(0.25), share(0.5), share(0.75), t_err(&last.translation), t_err(&a.translation)
                        );
                        print!("\t");
                        for swing in [0.0, 0.5, 0.75, 1.0] {
                            for twist in [0.0, 0.5, 0.75, 1.0] {
                                print!("{:.3},", split(swing, twist));
                            }
                        }
                        let from_init = aligned_rotation(&cfg, t, &det.points, &det.initial.rotation, &last.translation, &last.size);
                        let (e, c) = from_init.map_or((f64::NAN, f64::NAN), |a| (err(&a.rotation), a.cost));
                        print!("\t{:.3}\t{e:.3}\t{c:.5}", err(&det.initial.rotation));
                        println!();
                    }
                    None => println!("{}\t{c}\t{}\t{:.3}\t{name}\tnan\tnan\tnan\tnan\t{:.5},{:.5},{:.5}", det.id, sym as u8, err(&last.rotation), gt.estimate.size.x, gt.estimate.size.y, gt.estimate.size.z),
                }
            }
        }
    }
    Ok(())
}
