//! What the final alignment ([`georef::refine::align`]) does to each detection of a bag
//! with ground truth: the network's last rotation error, the error with the whole fitted
//! turn, the fit's own statistics, and the ICP baseline's error, one line per detection
//! (tab-separated) for the analysis in docs/training.md, "Session 19". `SCALE_PRIOR=w` (or
//! `none`: the fit at the network's size), `POINTS=n`, `ITERATIONS=n` and `DECAY=f` change
//! the fit's settings; `ICP_VARIANTS=1` adds the ICP baseline started from the network's
//! estimate, without its visibility z-buffer and without its scale.
//!
//! ```sh
//! cargo run --release --example align_probe -- runs/val-train-default.mcap > /tmp/probe.tsv
//! ```

use anyhow::Context;
use georef::calibrate::frames_with_truth;
use georef::eval::rotation_error_deg;
use georef::geometry::Category;
use georef::icp::{IcpConfig, IcpRefiner};
use georef::priors::Priors;
use georef::refine::align::{aligned_rotation, applied_rotation, AlignConfig, AlignPrior};
use georef::refine::{PoseRefiner, RefineOptions};
use std::collections::BTreeMap;
use std::path::Path;

mod probe;

fn main() -> anyhow::Result<()> {
    let bag = std::env::args().nth(1).context("usage: align_probe BAG")?;
    let priors = Priors::load_dir(&Priors::shipped_dir())?;
    let icp = IcpRefiner::new(&priors, IcpConfig::default());
    let icp_novis = IcpRefiner::new(&priors, IcpConfig { visibility: false, ..IcpConfig::default() });
    let icp_noscale = IcpRefiner::new(&priors, IcpConfig { estimate_scale: false, ..IcpConfig::default() });
    let aligns: BTreeMap<Category, AlignPrior> =
        Category::ALL.iter().filter_map(|c| Some((*c, AlignPrior::new(priors.get(*c)?)))).collect();
    let refiner = probe::unaligned_refiner(priors)?;
    let (frames, _) = frames_with_truth(Path::new(&bag))?;
    let options = RefineOptions::default();
    // `SCALE_PRIOR=w` (or `none`), `POINTS=n`, `ITERATIONS=n`, `DECAY=f` probe other settings.
    let cfg = probe::from_env(match std::env::var("SCALE_PRIOR").ok().as_deref() {
        None => AlignConfig::default(),
        Some("none") => AlignConfig { estimate_scale: false, ..AlignConfig::default() },
        Some(w) => AlignConfig { scale_prior: w.parse()?, ..AlignConfig::default() },
    })?;
    println!("id\tcategory\tsym\tt_cm\tinit\tnet\tfull\tturn\tshift_cm\tin_before\tin_after\ticp\ticp_t_cm\ticp_net\tnovis\tnoscale\tshares");
    for frame in &frames {
        let nets = refiner.refine_batch(&frame.camera, &frame.detections, &options);
        let icps = icp.refine_batch(&frame.camera, &frame.detections, &options);
        // The ICP baseline started from the network's last estimate.
        let from_net: Vec<georef::refine::Detection> = frame
            .detections
            .iter()
            .zip(&nets)
            .map(|(d, n)| {
                let mut d = d.clone();
                if let Ok(n) = n {
                    d.initial = *n.trajectory.last().expect("a trajectory");
                }
                d
            })
            .collect();
        // The ICP from the network's estimate, and without its visibility or its scale:
        // slow, so only with `ICP_VARIANTS=1`.
        let variants = std::env::var("ICP_VARIANTS").is_ok_and(|v| v == "1");
        let run = |r: &IcpRefiner| if variants { r.refine_batch(&frame.camera, &from_net, &options) } else { Vec::new() };
        let (icp_nets, novis, noscale) = (run(&icp), run(&icp_novis), run(&icp_noscale));
        let pad = |v: Vec<Result<georef::refine::Refinement, georef::refine::RefineError>>| v.into_iter().map(Some).chain(std::iter::repeat_with(|| None));
        for ((((((det, gt), net), icp), icp_net), novis), noscale) in frame.detections.iter().zip(&frame.truth).zip(nets).zip(icps).zip(pad(icp_nets)).zip(pad(novis)).zip(pad(noscale)) {
            let (Ok(net), Ok(icp)) = (net, icp) else { continue };
            let c = net.category;
            let sym = c.is_y_symmetric() || (c == Category::Mug && gt.handle_visible == Some(false));
            let truth = &gt.estimate;
            let last = net.trajectory.last().context("a trajectory")?;
            let err = |r: &nalgebra::Matrix3<f64>| rotation_error_deg(r, &truth.rotation, sym);
            let a = aligned_rotation(&cfg, &aligns[&c], &det.points, &last.rotation, &last.translation, &last.size);
            // The error at shares 0.1, 0.2, …, 1 of the turn as the refiner applies it.
            let shares: Vec<String> = (1..=10)
                .map(|k| {
                    a.map_or("nan".into(), |a| format!("{:.3}", err(&applied_rotation(c, &last.rotation, &a.rotation, k as f64 / 10.0))))
                })
                .collect();
            let icp_last = icp.trajectory.last().context("a trajectory")?;
            let na = f64::NAN;
            let variant = |v: Option<Result<georef::refine::Refinement, _>>| match v {
                Some(Ok(r)) => r.trajectory.last().map_or(na, |p| err(&p.rotation)),
                _ => na,
            };
            println!(
                "{}\t{c}\t{}\t{:.3}\t{:.3}\t{:.3}\t{:.3}\t{:.3}\t{:.3}\t{:.4}\t{:.4}\t{:.3}\t{:.3}\t{:.3}\t{:.3}\t{:.3}\t{}",
                det.id,
                sym as u8,
                (last.translation - truth.translation).norm() * 100.0,
                err(&net.trajectory[0].rotation),
                err(&last.rotation),
                a.map_or(na, |a| err(&a.rotation)),
                a.map_or(na, |a| a.turn_deg),
                a.map_or(na, |a| a.shift_m * 100.0),
                a.map_or(na, |a| a.inliers_before),
                a.map_or(na, |a| a.inliers_after),
                err(&icp_last.rotation),
                (icp_last.translation - truth.translation).norm() * 100.0,
                variant(icp_net),
                variant(novis),
                variant(noscale),
                shares.join(","),
            );
        }
    }
    Ok(())
}
