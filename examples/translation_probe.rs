//! Probes a trained model's translation, one step of the refiner as the node runs it:
//! when the observed object moves by 1 cm (estimate fixed), the refined translation
//! should move by 1 cm with it; when the estimate moves by 1 cm (object fixed), the
//! refined translation should not move.
//! Per category, as medians over held-out objects of the train instances, and for the
//! halves of each category whose observed points span more or less of the box (the mean
//! over the object's axes of the points' extent over the box's); docs/training.md
//! ("Session 14" and "Session 15") reports it for the shipped model.
//!
//! It first prints what an estimator that reads only the observed points' centroid could
//! at best follow (no network involved); `--scale` and `--cloud prior` separate the
//! objects' metric size and the match between the cloud and the prior from their shape.
//!
//! ```sh
//! cargo run --release --example translation_probe -- config/models/georef.safetensors
//! cargo run --release --example translation_probe -- config/models/georef.safetensors --scale 0.5
//! cargo run --release --example translation_probe -- config/models/georef.safetensors --cloud prior
//! ```

use anyhow::Context;
use candle_core::Device;
use georef::geometry::{Camera, Category, PoseEstimate};
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::refine::{Detection, GeoRefRefiner, PoseRefiner, RefineOptions};
use georef::synth::{ModelLibrary, SceneConfig, Split};
use georef::train::batch::Sample;
use georef::train::data::held_out_objects;
use nalgebra::{Point3, Vector3};
use std::path::PathBuf;

/// The probe's shift (metres), along each camera axis in turn.
const SHIFT_M: f64 = 0.01;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// What the probe refines.
#[derive(Debug, Clone, Copy, PartialEq, clap::ValueEnum)]
enum Cloud {
    /// The rendered, segmented view (as the node gets it).
    Observed,
    /// The category prior at the ground-truth pose and size instead: the whole surface,
    /// no noise, and exactly the shape the network is given as the prior.
    Prior,
}

#[derive(clap::Parser)]
struct Args {
    /// The model's weights (its config beside them).
    #[arg(default_value = "config/models/georef.safetensors")]
    weights: PathBuf,
    /// Scales each scene about the camera centre (clouds, translations, sizes and the
    /// shift): the images, and so the image-space update, stay the same, only the
    /// objects' metric size changes.
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// The cloud each step refines.
    #[arg(long, value_enum, default_value = "observed")]
    cloud: Cloud,
    /// Frames drawn for the centroid-shrinkage table (no network involved).
    #[arg(long, default_value_t = 400)]
    shrinkage_frames: u64,
}

/// The probe's objects, scaled about the camera centre and given the chosen cloud.
fn transformed(objects: Vec<(Sample, PoseEstimate)>, args: &Args, priors: &Priors) -> anyhow::Result<Vec<(Sample, PoseEstimate)>> {
    let c = args.scale;
    anyhow::ensure!(c.is_finite() && c > 0.0, "--scale {c} must be positive");
    objects
        .into_iter()
        .map(|(mut s, mut init)| {
            if args.cloud == Cloud::Prior {
                let prior = priors.get(s.category).with_context(|| format!("no prior for {}", s.category.name()))?;
                let (r, t, size) = (s.gt.rotation, s.gt.translation, s.gt.size);
                s.points = prior.iter().map(|p| Point3::from((r * p.cast::<f64>().component_mul(&size) + t).cast::<f32>())).collect();
            }
            s.points.iter_mut().for_each(|p| *p = Point3::from(p.coords * c as f32));
            s.gt.translation *= c;
            s.gt.size *= c;
            init.translation *= c;
            init.size *= c;
            Ok((s, init))
        })
        .collect()
}

/// Per category and camera axis, the share of a translation error that the best
/// (least-squares) correction from the observed centroid alone would remove: an estimator
/// that knows only where the points' centroid is, and how far on average a category's
/// centroid lies from its box centre, trusts it by `σ0² / (σ0² + σc²)` (σ0: the initial
/// translation error's spread, σc: that of the centroid's offset from the box centre
/// across views). A network that reads no more than the centroid cannot follow the
/// object by more; one that reads the shape can.
fn centroid_shrinkage(objects: &[(Sample, PoseEstimate)]) {
    println!();
    println!("centroid-only estimator: spread of the initial error (σ0) and of the centroid's offset from the box centre (σc), cm; its gain σ0²/(σ0²+σc²)");
    println!("class        n   σ0 x / y / z          σc x / y / z          gain x / y / z");
    for category in Category::ALL {
        let mine: Vec<&(Sample, PoseEstimate)> = objects.iter().filter(|(s, _)| s.category == category).collect();
        if mine.len() < 2 {
            continue;
        }
        let spread = |v: &[Vector3<f64>]| {
            let n = v.len() as f64;
            let m = v.iter().sum::<Vector3<f64>>() / n;
            v.iter().map(|x| (x - m).component_mul(&(x - m))).sum::<Vector3<f64>>() / n
        };
        let offsets: Vec<Vector3<f64>> = mine
            .iter()
            .map(|(s, _)| s.points.iter().map(|p| p.coords.cast::<f64>()).sum::<Vector3<f64>>() / s.points.len() as f64 - s.gt.translation)
            .collect();
        let errors: Vec<Vector3<f64>> = mine.iter().map(|(s, init)| init.translation - s.gt.translation).collect();
        let (vc, v0) = (spread(&offsets), spread(&errors));
        let gain = v0.component_div(&(v0 + vc));
        let cm = |v: Vector3<f64>| v.map(|x| 100.0 * x.sqrt());
        let (s0, sc) = (cm(v0), cm(vc));
        println!(
            "{:<8} {:>5}   {:>5.2} {:>5.2} {:>5.2}     {:>5.2} {:>5.2} {:>5.2}     {:>5.2} {:>5.2} {:>5.2}",
            category.name(),
            mine.len(),
            s0.x,
            s0.y,
            s0.z,
            sc.x,
            sc.y,
            sc.z,
            gain.x,
            gain.y,
            gain.z
        );
    }
}

fn main() -> anyhow::Result<()> {
    let args = <Args as clap::Parser>::parse();
    let device = Device::Cpu;
    let cfg = Config::load(&Config::path_beside(&args.weights)).context("reading the model config beside the weights")?;
    let net = GeoRef::load(&cfg, &args.weights, &device)?;
    let library = ModelLibrary::load(&ModelLibrary::default_dir())?;
    let priors = Priors::load_dir(&Priors::shipped_dir())?;
    let camera = Camera::REAL275;
    // Train instances as the training runs' held-out set draws them, more frames of them.
    let scene = SceneConfig { split: Split::Train, seed: 1 ^ 0x4_e1d0, max_points: 1200, ..SceneConfig::default() };
    centroid_shrinkage(&held_out_objects(&scene, &library, args.shrinkage_frames)?);
    let objects = held_out_objects(&scene, &library, 48)?;
    let objects = transformed(objects, &args, &priors)?;
    let shift_m = SHIFT_M * args.scale;

    // The translation one step of the product's refiner gives; the sampling seed is
    // fixed so that two calls differ only by what the caller changed.
    let refiner = GeoRefRefiner::new(net, priors, device);
    let refined = |s: &Sample, init: &PoseEstimate| -> anyhow::Result<Vector3<f64>> {
        let detection = Detection { id: String::new(), class: s.category.name().into(), initial: *init, points: s.points.clone() };
        let mut out = refiner.refine_batch(&camera, &[detection], &RefineOptions { iterations: 1, seed: 1, first_step: 1 });
        let r = out.pop().context("no result")?.map_err(|e| anyhow::anyhow!("{:?}: {}", e.code, e.reason))?;
        Ok(r.trajectory.last().context("an empty trajectory")?.translation)
    };

    // How much of its box an object's observed points span: near 1 when the view shows
    // the whole extent along every object axis. Points outside the box (mask leakage,
    // flying pixels) are left out, or they would make every view look complete.
    let spanned = |s: &Sample| -> f64 {
        let local: Vec<Vector3<f64>> = s
            .points
            .iter()
            .map(|p| s.gt.rotation.transpose() * (p.coords.cast::<f64>() - s.gt.translation))
            .filter(|v| (0..3).all(|i| v[i].abs() <= 0.5 * s.gt.size[i]))
            .collect();
        if local.is_empty() {
            return 0.0;
        }
        (0..3)
            .map(|i| {
                let (lo, hi) = local.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v[i]), hi.max(v[i])));
                ((hi - lo) / s.gt.size[i]).min(1.0)
            })
            .sum::<f64>()
            / 3.0
    };

    println!();
    println!("per axis (x, y, z of the camera): how far the refined translation moves, as a share of a {shift_m} m shift");
    println!("class, box spanned        n   object moved (ideal 1)      estimate moved (ideal 0)    |dt| before → after one step, cm");
    for category in Category::ALL {
        let mut all: Vec<(f64, &(Sample, PoseEstimate))> =
            objects.iter().filter(|(s, _)| s.category == category).map(|o| (spanned(&o.0), o)).collect();
        if all.is_empty() {
            continue;
        }
        all.sort_by(|a, b| a.0.total_cmp(&b.0));
        let half = all.len() / 2;
        let low = format!("{:.2}–{:.2}", all[0].0, all[half.saturating_sub(1)].0);
        let high = format!("{:.2}–{:.2}", all[half].0, all[all.len() - 1].0);
        let groups = [("all".to_string(), &all[..]), (low, &all[..half]), (high, &all[half..])];
        for (label, group) in groups {
            if group.is_empty() {
                continue;
            }
            let mine: Vec<&(Sample, PoseEstimate)> = group.iter().map(|(_, o)| *o).collect();
            let (mut follow, mut stay) = (vec![Vec::new(); 3], vec![Vec::new(); 3]);
            let (mut before, mut after) = (Vec::new(), Vec::new());
            for (sample, init) in mine.iter().map(|p| (&p.0, &p.1)) {
                let t0 = refined(sample, init)?;
                before.push((init.translation - sample.gt.translation).norm() * 100.0);
                after.push((t0 - sample.gt.translation).norm() * 100.0);
                for axis in 0..3 {
                    let shift = Vector3::ith(axis, shift_m);
                    let mut moved = sample.clone();
                    moved.points = sample.points.iter().map(|p| Point3::from(p.coords + shift.cast::<f32>())).collect();
                    follow[axis].push((refined(&moved, init)? - t0)[axis] / shift_m);
                    let est = PoseEstimate { translation: init.translation + shift, ..*init };
                    stay[axis].push((refined(sample, &est)? - t0)[axis] / shift_m);
                }
            }
            let m = |v: &mut Vec<Vec<f64>>| [median(&mut v[0]), median(&mut v[1]), median(&mut v[2])];
            let (f, s) = (m(&mut follow), m(&mut stay));
            println!(
                "{:<8} {:<12} {:>5}   {:>6.2} {:>6.2} {:>6.2}        {:>6.2} {:>6.2} {:>6.2}        {:.2} → {:.2}",
                category.name(),
                label,
                mine.len(),
                f[0],
                f[1],
                f[2],
                s[0],
                s[1],
                s[2],
                median(&mut before),
                median(&mut after)
            );
        }
    }
    Ok(())
}
