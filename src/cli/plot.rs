//! `georef plot`: the pictures of the training work — metrics over refinement
//! iterations, training/held-out loss curves, and detections before/after.

use super::replay::{Method, RefinerArgs};
use georef::replay::{replay, ReplayOptions};
use anyhow::{bail, Context};
use georef::eval::confidence::{confidence_from_bag, spearman, Confidence};
use georef::eval::sequence::{present_mean, sequence_from_bag, Sequence, Variant, BUCKETS};
use georef::eval::{Metrics, METRIC_NAMES};
use georef::geometry::{Camera, PoseEstimate};
use georef::refine::{Detection, RefineOptions};
use georef::synth::{Frame, ModelLibrary, SceneConfig, SceneGenerator, Split};
use georef::train::log::{self, LogRecord};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Arguments of this subcommand.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// Metrics after each refinement iteration: replays a bag with GeoReF (and ICP for
    /// the reference lines), draws the plot and writes the numbers as JSON and as
    /// Markdown tables.
    Metrics {
        /// The benchmark bag (with ground truth).
        #[arg(long)]
        bag: PathBuf,
        /// Refinement iterations of GeoReF.
        #[arg(long, default_value_t = 4)]
        iterations: usize,
        /// The GeoReF refiner (ICP is run with the same priors).
        #[command(flatten)]
        refiner: RefinerArgs,
        /// Skip the ICP baseline.
        #[arg(long)]
        no_icp: bool,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Also write every row (initial, iterations, ICP) as JSON here.
        #[arg(long)]
        json_out: Option<PathBuf>,
        /// Also write Markdown tables (mean per stage; per category) here.
        #[arg(long)]
        markdown_out: Option<PathBuf>,
    },
    /// Detections before and after refinement: the 3D boxes (initial red, refined
    /// green, ground truth blue) projected over the rendered depth image of synthetic
    /// frames, regenerated from the scene generator (same split and seed as a bag made
    /// by `georef synth` with default noise).
    Detections {
        /// Split of the frames.
        #[arg(long, default_value = "test")]
        split: Split,
        /// Scene seed (the bag's `georef synth --seed`).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Frame indices to draw (up to 4, tiled 2 × 2).
        #[arg(long, num_args = 1..=4, default_values_t = [0u64, 1, 2, 3])]
        frames: Vec<u64>,
        /// Refinement iterations.
        #[arg(long, default_value_t = 4)]
        iterations: usize,
        /// The REAL275 object models.
        #[arg(long, default_value_os_t = ModelLibrary::default_dir())]
        models: PathBuf,
        /// The refiner.
        #[command(flatten)]
        refiner: RefinerArgs,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
    /// Metrics against frames since the last detection on a sequence bag replayed with
    /// `--tracking` (`georef synth --sequence`): the last detection held, the refined
    /// pose of the last detection frame held, and tracking; writes the bucket table as
    /// Markdown too.
    OverTime {
        /// The replayed sequence bag.
        #[arg(long)]
        bag: PathBuf,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Also write the bucket table (Markdown) here.
        #[arg(long)]
        markdown_out: Option<PathBuf>,
    },
    /// The published fit as a confidence, on a replayed bag with ground truth: the
    /// refined translation error against the fit inlier fraction per category, and
    /// the metrics with predictions ranked by the fit instead of the detector score.
    Confidence {
        /// The replayed bag (e.g. `georef replay bags/bench.mcap --out ...`).
        #[arg(long)]
        bag: PathBuf,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Also write the rank correlations and both metric tables (Markdown) here.
        #[arg(long)]
        markdown_out: Option<PathBuf>,
    },
    /// Loss curves of a training run (its `log.jsonl`).
    Losses {
        /// The training log.
        #[arg(long)]
        log: PathBuf,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.what {
        What::Metrics { bag, iterations, refiner, no_icp, out, json_out, markdown_out } => {
            let rows = |r: &RefinerArgs, iterations: usize| -> anyhow::Result<Vec<(String, Metrics)>> {
                let refiner = r.build()?;
                // Only the metrics are wanted; the output bag is scratch.
                let scratch = tempfile::tempdir().context("creating a scratch directory")?;
                let tmp = scratch.path().join("replayed.mcap");
                let options = ReplayOptions { refine: RefineOptions { iterations, seed: 0, first_step: 1 }, ..ReplayOptions::default() };
                let summary = replay(&bag, &tmp, refiner.as_ref(), &options, &mut |_, _| {});
                let summary = summary.with_context(|| format!("replaying {} with {}", bag.display(), refiner.name()))?;
                summary.metrics.with_context(|| format!("{} has no ground truth", bag.display()))
            };
            let stages = rows(&refiner, iterations)?;
            let icp = if no_icp {
                None
            } else {
                // The same number of steps as GeoReF (`georef replay --method icp` by
                // default): one step was a weaker baseline than the one users get.
                let icp_args = RefinerArgs { method: Method::Icp, keep_best_fit: None, ..refiner.clone() };
                rows(&icp_args, iterations)?.pop().map(|(_, m)| m)
            };
            let metrics: Vec<Metrics> = stages.iter().map(|(_, m)| m.clone()).collect();
            georef::atomic::write_with(&out, |p| plot_metrics(&metrics, icp.as_ref(), p))?;
            let mut labelled: Vec<(String, Metrics)> = vec![("initial".into(), metrics[0].clone())];
            if let Some(icp) = &icp {
                labelled.push(("ICP".into(), icp.clone()));
            }
            for (k, m) in metrics.iter().enumerate().skip(1) {
                labelled.push((format!("GeoReF it. {k}"), m.clone()));
            }
            if let Some(path) = json_out {
                let obj: serde_json::Map<String, serde_json::Value> =
                    labelled.iter().map(|(l, m)| Ok((l.clone(), serde_json::to_value(m)?))).collect::<anyhow::Result<_>>()?;
                georef::atomic::write(&path, serde_json::to_string_pretty(&obj)? + "\n")
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if let Some(path) = markdown_out {
                georef::atomic::write(&path, markdown_tables(&labelled)).with_context(|| format!("writing {}", path.display()))?;
            }
        }
        What::Detections { split, seed, frames, iterations, models, refiner, out } => {
            let library = ModelLibrary::load(&models).with_context(|| format!("loading {}", models.display()))?;
            let generator = SceneGenerator::new(&library, SceneConfig { split, seed, ..SceneConfig::default() })?;
            let refiner = refiner.build()?;
            let options = RefineOptions { iterations, seed: 0, first_step: 1 };
            let mut panels = Vec::new();
            for &i in &frames {
                let frame = generator.frame(i);
                let dets: Vec<Detection> = frame
                    .objects
                    .iter()
                    .enumerate()
                    .map(|(k, o)| Detection {
                        id: format!("{i}-{k}"),
                        class: o.category.name().to_string(),
                        initial: o.initial,
                        points: o.points.clone(),
                    })
                    .collect();
                let refined: Vec<Option<PoseEstimate>> = refiner
                    .refine_batch(&frame.camera, &dets, &options)
                    .into_iter()
                    .map(|r| r.ok().and_then(|r| r.trajectory.last().copied()))
                    .collect();
                panels.push((frame, refined));
            }
            georef::atomic::write_with(&out, |p| plot_detections(&panels, refiner.name(), p))?;
        }
        What::OverTime { bag, out, markdown_out } => {
            let seq = sequence_from_bag(&bag).with_context(|| format!("reading {}", bag.display()))?;
            if seq.frames.is_empty() {
                bail!("{} has no annotated frame after a detection", bag.display());
            }
            plot_over_time(&seq, &out)?;
            if let Some(path) = markdown_out {
                std::fs::write(&path, over_time_markdown(&seq)).with_context(|| format!("writing {}", path.display()))?;
            }
        }
        What::Confidence { bag, out, markdown_out } => {
            let c = confidence_from_bag(&bag).with_context(|| format!("reading {}", bag.display()))?;
            if c.scored.is_empty() {
                bail!("{} has no refined detection with a ground truth of the same id", bag.display());
            }
            plot_confidence(&c, &out)?;
            if let Some(path) = markdown_out {
                std::fs::write(&path, confidence_markdown(&c)).with_context(|| format!("writing {}", path.display()))?;
            }
        }
        What::Losses { log: path, out } => {
            let records = log::read(&path).with_context(|| format!("reading {}", path.display()))?;
            georef::atomic::write_with(&out, |p| plot_losses(&records, p))?;
        }
    }
    Ok(())
}

/// The metrics drawn, with their JSON names.
const SHOWN: [(&str, &str); 6] = [
    ("IoU50", "iou50"),
    ("IoU75", "iou75"),
    ("5°2cm", "5deg2cm"),
    ("5°5cm", "5deg5cm"),
    ("10°2cm", "10deg2cm"),
    ("10°5cm", "10deg5cm"),
];

fn metric(m: &Metrics, key: &str) -> f64 {
    let v = m.mean.values();
    let i = METRIC_NAMES.iter().position(|n| *n == key).unwrap_or(0);
    v[i]
}

fn palette(i: usize) -> RGBColor {
    const C: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    C[i % C.len()]
}

/// Mean metrics over stages 0 (initial) … n, ICP as dashed horizontal lines.
fn plot_metrics(stages: &[Metrics], icp: Option<&Metrics>, out: &Path) -> anyhow::Result<()> {
    let root = BitMapBackend::new(out, (900, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let last = (stages.len() - 1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption("NOCS metrics over GeoReF iterations (mean of 6 categories)", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-0.2f64..last + 1.3, 0f64..100f64)?;
    chart
        .configure_mesh()
        .x_desc("iteration (0 = initial pose)")
        .y_desc("mAP (%)")
        .x_labels(4 * stages.len() + 4)
        .x_label_formatter(&|x| if (x - x.round()).abs() < 1e-6 && *x >= 0.0 && *x <= last { format!("{x:.0}") } else { String::new() })
        .draw()?;
    for (i, (label, key)) in SHOWN.iter().enumerate() {
        let col = palette(i);
        let pts: Vec<(f64, f64)> = stages.iter().enumerate().map(|(k, m)| (k as f64, metric(m, key))).collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, col.filled())))?;
        if let Some(icp) = icp {
            let v = metric(icp, key);
            chart.draw_series(DashedLineSeries::new(vec![(0.0, v), (last, v)], 6, 4, col.stroke_width(1)))?;
        }
    }
    if icp.is_some() {
        chart
            .draw_series(std::iter::once(PathElement::new(vec![(0.0, -10.0), (0.0, -10.0)], BLACK)))?
            .label("dashed: ICP")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 6, y), (x + 10, y), (x + 16, y)], BLACK.stroke_width(1)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Training loss (final step, per record) and held-out loss and 5°2cm over iterations.
fn plot_losses(records: &[LogRecord], out: &Path) -> anyhow::Result<()> {
    let mut train = Vec::new();
    let mut held = Vec::new();
    let mut acc = Vec::new();
    for r in records {
        match r {
            LogRecord::Train { iteration, loss, .. } => {
                if let Some(l) = loss.last() {
                    train.push((*iteration as f64, l.total));
                }
            }
            LogRecord::Eval { iteration, report, .. } => {
                held.push((*iteration as f64, report.score()));
                if let Some(a) = report.within_5deg_2cm.last() {
                    acc.push((*iteration as f64, 100.0 * a));
                }
            }
        }
    }
    if train.is_empty() {
        bail!("the log has no training records");
    }
    let x_max = train.iter().chain(&held).map(|p| p.0).fold(1.0, f64::max);
    let y_max = train.iter().chain(&held).map(|p| p.1).fold(0.0, f64::max).max(1e-3) * 1.05;
    let root = BitMapBackend::new(out, (900, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(420);
    let mut chart = ChartBuilder::on(&top)
        .caption("Training loss (sum over the loss terms, last refinement step)", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0f64..x_max, 0f64..y_max)?;
    chart.configure_mesh().x_desc("iteration").y_desc("loss").draw()?;
    chart
        .draw_series(LineSeries::new(train, palette(0).stroke_width(1)))?
        .label("train (mean since previous record)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], palette(0).stroke_width(2)));
    chart
        .draw_series(LineSeries::new(held.clone(), palette(3).stroke_width(2)))?
        .label("held-out synthetic set (train instances, unseen views)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], palette(3).stroke_width(2)));
    chart.draw_series(held.iter().map(|&p| Circle::new(p, 3, palette(3).filled())))?;
    chart.configure_series_labels().background_style(WHITE.mix(0.9)).border_style(BLACK).draw()?;

    let mut c2 = ChartBuilder::on(&bottom)
        .caption("Held-out 5°2cm after the last step (%)", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0f64..x_max, 0f64..100f64)?;
    c2.configure_mesh().x_desc("iteration").y_desc("%").draw()?;
    c2.draw_series(LineSeries::new(acc.clone(), palette(2).stroke_width(2)))?;
    c2.draw_series(acc.iter().map(|&p| Circle::new(p, 3, palette(2).filled())))?;
    root.present()?;
    Ok(())
}

/// The 12 edges of a box by corner index (bit i of the index: sign of axis i).
const BOX_EDGES: [(usize, usize); 12] =
    [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];

/// The image position of a camera-frame point, if it is in front of the camera.
fn project(c: &Camera, p: &nalgebra::Point3<f64>) -> Option<(i32, i32)> {
    (p.z > 1e-3).then(|| ((c.fx * p.x / p.z + c.cx).round() as i32, (c.fy * p.y / p.z + c.cy).round() as i32))
}

/// Frames tiled 2 × 2: depth in grey (near bright), boxes on top.
fn plot_detections(panels: &[(Frame, Vec<Option<PoseEstimate>>)], method: &str, out: &Path) -> anyhow::Result<()> {
    if panels.is_empty() {
        bail!("no frames to draw");
    }
    let (w, h) = (panels[0].0.camera.width, panels[0].0.camera.height);
    let cols = panels.len().min(2) as u32;
    let rows = panels.len().div_ceil(2) as u32;
    let root = BitMapBackend::new(out, (w * cols, h * rows + 30)).into_drawing_area();
    root.fill(&BLACK)?;
    let (legend, body) = root.split_vertically(30);
    legend.draw(&Text::new(
        format!("red: initial   green: {method} after refinement   blue: ground truth"),
        (10, 6),
        ("sans-serif", 18).into_font().color(&WHITE),
    ))?;
    for (k, (frame, refined)) in panels.iter().enumerate() {
        let (ox, oy) = ((k as u32 % 2 * w) as i32, (k as u32 / 2 * h) as i32);
        let cam = &frame.camera;
        let finite: Vec<f32> = frame.depth.iter().copied().filter(|d| d.is_finite()).collect();
        let near = finite.iter().copied().fold(f32::INFINITY, f32::min);
        let far = finite.iter().copied().fold(0.0f32, f32::max).max(near + 1e-3);
        for (i, d) in frame.depth.iter().enumerate() {
            if d.is_finite() {
                let g = (235.0 - 200.0 * (d - near) / (far - near)).clamp(0.0, 255.0) as u8;
                body.draw_pixel((ox + (i as u32 % w) as i32, oy + (i as u32 / w) as i32), &RGBColor(g, g, g))?;
            }
        }
        let draw_box = |pose: &PoseEstimate, color: RGBColor| -> anyhow::Result<()> {
            let corners = pose.box_corners();
            for (a, b) in BOX_EDGES {
                if let (Some(p), Some(q)) = (project(cam, &corners[a]), project(cam, &corners[b])) {
                    body.draw(&PathElement::new(vec![(ox + p.0, oy + p.1), (ox + q.0, oy + q.1)], color.stroke_width(2)))?;
                }
            }
            Ok(())
        };
        for (o, r) in frame.objects.iter().zip(refined) {
            draw_box(&o.gt, RGBColor(60, 120, 255))?;
            draw_box(&o.initial, RGBColor(230, 40, 40))?;
            if let Some(r) = r {
                draw_box(r, RGBColor(40, 220, 60))?;
            }
        }
        body.draw(&Text::new(
            format!("frame {}", frame.index),
            (ox + 8, oy + 8),
            ("sans-serif", 16).into_font().color(&YELLOW),
        ))?;
    }
    root.present()?;
    Ok(())
}

/// Markdown: the mean of every stage, then one table per category.
fn markdown_tables(rows: &[(String, Metrics)]) -> String {
    use std::fmt::Write;
    let head = |s: &mut String, first: &str| {
        let _ = writeln!(s, "| {first} | IoU25 | IoU50 | IoU75 | 5°2cm | 5°5cm | 10°2cm | 10°5cm | 10°10cm | 5° | 10° | 2cm | 5cm |");
        let _ = writeln!(s, "|---|{}", "---:|".repeat(12));
    };
    let line = |s: &mut String, label: &str, v: [f64; 12]| {
        let cells: Vec<String> = v.iter().map(|x| format!("{x:.1}")).collect();
        let _ = writeln!(s, "| {label} | {} |", cells.join(" | "));
    };
    let mut s = String::new();
    let _ = writeln!(s, "Mean over the six categories (mAP, %):\n");
    head(&mut s, "method");
    for (l, m) in rows {
        line(&mut s, l, m.mean.values());
    }
    for c in georef::geometry::Category::ALL {
        let _ = writeln!(s, "\n{c}:\n");
        head(&mut s, "method");
        for (l, m) in rows {
            line(&mut s, l, m.per_class.get(&c).copied().unwrap_or_default().values());
        }
    }
    s
}

/// 5°2cm and 2cm (mean over the categories present) per frames-since-detection value,
/// one line per scoring.
fn plot_over_time(seq: &Sequence, out: &Path) -> anyhow::Result<()> {
    let max = seq.max_since();
    let root = BitMapBackend::new(out, (1000, 460)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, 2));
    let metrics: [(&str, fn(&georef::eval::MetricSet) -> f64); 2] = [("5°2cm", |m| m.deg5_cm2), ("2cm", |m| m.cm2)];
    for (panel, (name, get)) in panels.iter().zip(metrics) {
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{name} vs frames since detection"), ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(45)
            .build_cartesian_2d(-0.3f64..max as f64 + 0.3, 0f64..100f64)?;
        chart.configure_mesh().x_desc("frames since the last detection (30 Hz)").y_desc("mAP (%)").draw()?;
        for (i, v) in Variant::ALL.iter().enumerate() {
            let col = palette(i);
            let pts: Vec<(f64, f64)> = (0..=max)
                .filter_map(|k| seq.metrics(*v, k, k).map(|(m, _)| (k as f64, get(&present_mean(&m)))))
                .collect();
            let label = match v {
                Variant::Published => "tracking",
                other => other.label(),
            };
            chart
                .draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, col.filled())))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

/// Markdown: per scoring and bucket, the mean (over the categories present) metrics.
fn over_time_markdown(seq: &Sequence) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "| scoring | frames since detection | frames | IoU50 | IoU75 | 5°2cm | 5°5cm | 10°2cm | 2cm | 5cm |");
    let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for v in Variant::ALL {
        for (label, first, last) in BUCKETS {
            let Some((m, n)) = seq.metrics(v, first, last) else { continue };
            let x = present_mean(&m);
            let name = if v == Variant::Published { "tracking" } else { v.label() };
            let _ = writeln!(
                s,
                "| {name} | {label} | {n} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
                x.iou50, x.iou75, x.deg5_cm2, x.deg5_cm5, x.deg10_cm2, x.cm2, x.cm5
            );
        }
    }
    s
}

/// Translation error against the fit inlier fraction, one panel per category; green:
/// within 5°2cm, orange: within 10°5cm, red: neither.
fn plot_confidence(c: &Confidence, out: &Path) -> anyhow::Result<()> {
    let root = BitMapBackend::new(out, (1200, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((2, 3));
    for (panel, cat) in panels.iter().zip(georef::geometry::Category::ALL) {
        let pts: Vec<_> = c.scored.iter().filter(|s| s.category == cat).collect();
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{cat} ({} refined)", pts.len()), ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(40)
            .build_cartesian_2d(0f64..1f64, 0f64..8f64)?;
        chart.configure_mesh().x_desc("fit inlier fraction (1 cm)").y_desc("translation error (cm)").draw()?;
        chart.draw_series(pts.iter().map(|s| {
            let col = if s.rotation_error_deg <= 5.0 && s.translation_error_cm <= 2.0 {
                RGBColor(40, 170, 60)
            } else if s.rotation_error_deg <= 10.0 && s.translation_error_cm <= 5.0 {
                RGBColor(240, 150, 20)
            } else {
                RGBColor(214, 39, 40)
            };
            Circle::new((s.fit, s.translation_error_cm.min(7.9)), 3, col.filled())
        }))?;
    }
    root.present()?;
    Ok(())
}

/// Markdown: per category the rank correlation of the fit with the errors, then the
/// metrics ranked by detector score and by fit.
fn confidence_markdown(c: &Confidence) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "| class | refined | median fit | Spearman(fit, translation error) | Spearman(fit, rotation error) | Spearman(score, translation error) |");
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
    for cat in georef::geometry::Category::ALL {
        let pts: Vec<_> = c.scored.iter().filter(|x| x.category == cat).collect();
        let fit: Vec<f64> = pts.iter().map(|x| x.fit).collect();
        let te: Vec<f64> = pts.iter().map(|x| x.translation_error_cm).collect();
        let re: Vec<f64> = pts.iter().map(|x| x.rotation_error_deg).collect();
        let score: Vec<f64> = pts.iter().map(|x| x.score).collect();
        let mut sorted = fit.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
        let _ = writeln!(
            s,
            "| {cat} | {} | {median:.2} | {:.2} | {:.2} | {:.2} |",
            pts.len(),
            spearman(&fit, &te),
            spearman(&fit, &re),
            spearman(&score, &te)
        );
    }
    s.push('\n');
    let rows = vec![
        ("ranked by detector score".to_string(), georef::eval::evaluate(&c.by_score)),
        ("ranked by fit".to_string(), georef::eval::evaluate(&c.by_fit)),
    ];
    s + &markdown_tables(&rows)
}
