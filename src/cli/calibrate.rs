//! `georef calibrate --bag VAL.mcap --model M.safetensors`: fit the refiner's step gains,
//! final-alignment shares, twist margins and box growth (`refine::gains`) on bags with ground truth and
//! write them beside the weights.

use anyhow::{ensure, Context};
use georef::atomic::refuse_overwriting;
use georef::calibrate::{fit_alignment, fit_extent, fit_gains, frames_with_truth, FitConfig};
use georef::refine::gains::StepGains;
use georef::refine::GeoRefRefiner;
use std::path::PathBuf;

use super::replay::{load_network, shipped_model};
use candle_core::Device;
use georef::priors::Priors;

/// Arguments of `georef calibrate`.
#[derive(clap::Args)]
pub struct Args {
    /// A bag of *training* instances with ground truth (repeatable; MCAP or rosbag2
    /// directory). Never fit on the instances a benchmark scores.
    #[arg(long = "bag", required = true)]
    pub bags: Vec<PathBuf>,
    /// The weights whose gains are fitted. Default: config/models/georef.safetensors.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Steps to fit (runs with more steps reuse the last one's gains).
    #[arg(long, default_value_t = 4)]
    pub steps: usize,
    /// Where to write the gains. Default: `<stem>.steps.json` beside the weights, which
    /// every subcommand and the node then load with them.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `georef calibrate`.
pub fn run(args: Args) -> anyhow::Result<()> {
    ensure!((1..=georef::refine::gains::MAX_STEPS).contains(&args.steps), "--steps must be within 1..={}", georef::refine::gains::MAX_STEPS);
    let model = args.model.clone().unwrap_or_else(shipped_model);
    let out = args.out.clone().unwrap_or_else(|| StepGains::path_beside(&model));
    let inputs: Vec<&std::path::Path> = args.bags.iter().map(PathBuf::as_path).chain([model.as_path()]).collect();
    refuse_overwriting(&inputs, &out)?;
    let mut frames = Vec::new();
    for bag in &args.bags {
        let (f, count) = frames_with_truth(bag).with_context(|| format!("reading {}", bag.display()))?;
        println!("{}: {} detections with ground truth, {} without", bag.display(), count.paired, count.unpaired);
        frames.extend(f);
    }
    let (network, _) = load_network(&model)?;
    let priors = Priors::load_dir(&Priors::shipped_dir()).context("loading the category priors")?;
    let refiner = GeoRefRefiner::new(network, priors, Device::Cpu);
    let cfg = FitConfig { steps: args.steps, ..FitConfig::default() };
    let (refiner, gains, fits) = fit_gains(refiner, &frames, &cfg)?;
    println!(
        "mean errors after each step, truncated at {} cm / {}° / {} (size, relative): no update → fitted gain → whole update",
        cfg.translation_cap_cm, cfg.rotation_cap_deg, cfg.size_cap
    );
    println!("{:<7} {:>4} {:>4}  {:>5} {:>5} {:>5}  {:>20} {:>20} {:>20}", "class", "step", "n", "g_t", "g_r", "g_s", "translation cm", "rotation °", "size");
    for f in &fits {
        let col = |i: usize| format!("{:.2}→{:.2}→{:.2}", f.unchanged[i], f.fitted[i], f.full[i]);
        println!(
            "{:<7} {:>4} {:>4}  {:>5.2} {:>5.2} {:>5.2}  {:>20} {:>20} {:>20}",
            f.category.name(),
            f.step,
            f.n,
            f.gain.translation,
            f.gain.rotation,
            f.gain.size,
            col(0),
            col(1),
            col(2)
        );
    }
    let (mut gains, aligns, finished) = fit_alignment(refiner, &frames, gains, &cfg)?;
    println!(
        "the final alignment's share of its turn, and the mean rotation error after step {} (°, truncated at {}): not aligned → fitted share → whole turn; \
         its share of the fitted centre's shift, and the mean translation error (cm, truncated at {}): network → fitted share → whole shift",
        cfg.steps, cfg.rotation_cap_deg, cfg.translation_cap_cm
    );
    println!(
        "(fit: the prior alone, or the best of the prior and the instance shapes, each detection's own instance left out, \
         a shape used when its cost undercuts the prior's by the margin; best share's error: prior / with shapes; \
         twist: for mugs, the prior's fit also started at 7 more turns about the axis, the best share's error with that search at its best margin, \
         @ the margin when it is used)"
    );
    println!(
        "{:<7} {:>4}  {:>5}  {:<6}  {:>6}  {:>20}  {:>13}  {:>8}  {:>12}  {:>6}  {:>20}",
        "class", "n", "share", "fit", "margin", "rotation °", "prior/shapes", "left out", "twist", "centre", "translation cm"
    );
    let margin = |a: &georef::calibrate::AlignFit| if a.shapes { format!("{:.3}", a.margin) } else { "-".into() };
    for a in &aligns {
        let shapes = a.prior_vs_shapes.1.map_or_else(|| "-".into(), |w| format!("{w:.2}"));
        let twist = match a.twist_tried {
            Some((e, m)) if a.twist => format!("{e:.2}@{m}"),
            Some((e, _)) => format!("{e:.2}(unused)"),
            None => "-".into(),
        };
        let centre = if a.gain > 0.0 { format!("{:.3}→{:.3}→{:.3}", a.centre_errors[0], a.centre_errors[1], a.centre_errors[2]) } else { "-".into() };
        println!(
            "{:<7} {:>4}  {:>5.2}  {:<6}  {:>6}  {:>20}  {:>13}  {:>8}  {:>12}  {:>6.2}  {:>20}",
            a.category.name(),
            a.n,
            a.gain,
            if a.shapes { "shapes" } else { "prior" },
            margin(a),
            format!("{:.2}→{:.2}→{:.2}", a.unchanged, a.fitted, a.full),
            format!("{:.2}/{shapes}", a.prior_vs_shapes.0),
            a.left_out,
            twist,
            a.centre,
            centre
        );
    }
    let (extent, extents) = fit_extent(&finished, &cfg);
    gains.extent = extent;
    println!(
        "the box grown to hold the observed points: mean translation error (cm, truncated at {}) and mean box error (1 − the benchmark's 3D IoU), share at IoU75, \
         box kept → grown with the best quantile and gate of those that do not raise the box error (used when the translation gains by more than 2 standard errors; \
         not tried for the bodies of revolution)",
        cfg.translation_cap_cm
    );
    println!("{:<7} {:>4}  {:>8}  {:>4}  {:>14}  {:>14}  {:>14}", "class", "n", "quantile", "gate", "translation cm", "box error", "IoU75");
    for e in &extents {
        let (q, g) = e.extent.map_or_else(|| ("-".to_string(), "-".to_string()), |x| (format!("{:.2}", x.quantile), format!("{:.2}", x.gate)));
        println!(
            "{:<7} {:>4}  {:>8}  {:>4}  {:>14}  {:>14}  {:>14}",
            e.category.name(),
            e.n,
            q,
            g,
            format!("{:.3}→{:.3}", e.translation[0], e.translation[1]),
            format!("{:.3}→{:.3}", e.box_error[0], e.box_error[1]),
            format!("{:.3}→{:.3}", e.iou75[0], e.iou75[1])
        );
    }
    let names: Vec<String> = args.bags.iter().map(|b| b.file_name().map_or_else(|| b.display().to_string(), |n| n.to_string_lossy().into_owned())).collect();
    gains.fitted_on = format!(
        "georef calibrate --steps {} on {} ({} detections), weights {}",
        args.steps,
        names.join(", "),
        fits.iter().filter(|f| f.step == 1).map(|f| f.n).sum::<usize>(),
        model.file_name().map_or_else(|| model.display().to_string(), |n| n.to_string_lossy().into_owned())
    );
    gains.save(&out).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}
