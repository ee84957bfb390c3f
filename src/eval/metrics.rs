//! The twelve NOCS numbers, per category and averaged, and their text tables.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::geometry::Category;

/// The metric names in [`MetricSet::values`] order, as the JSON output spells them.
pub const METRIC_NAMES: [&str; 12] = [
    "iou25",
    "iou50",
    "iou75",
    "5deg2cm",
    "5deg5cm",
    "10deg2cm",
    "10deg5cm",
    "10deg10cm",
    "5deg",
    "10deg",
    "2cm",
    "5cm",
];

/// Column headings of the text tables, in [`MetricSet::values`] order.
const HEADINGS: [&str; 12] = [
    "IoU25", "IoU50", "IoU75", "5°2cm", "5°5cm", "10°2cm", "10°5cm", "10°10cm", "5°", "10°", "2cm",
    "5cm",
];

/// The twelve average precisions of the NOCS benchmark, in percent.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MetricSet {
    /// 3D IoU above 25 %.
    pub iou25: f64,
    /// 3D IoU above 50 %.
    pub iou50: f64,
    /// 3D IoU above 75 %.
    pub iou75: f64,
    /// Rotation within 5° and translation within 2 cm.
    #[serde(rename = "5deg2cm")]
    pub deg5_cm2: f64,
    /// 5° and 5 cm.
    #[serde(rename = "5deg5cm")]
    pub deg5_cm5: f64,
    /// 10° and 2 cm.
    #[serde(rename = "10deg2cm")]
    pub deg10_cm2: f64,
    /// 10° and 5 cm.
    #[serde(rename = "10deg5cm")]
    pub deg10_cm5: f64,
    /// 10° and 10 cm.
    #[serde(rename = "10deg10cm")]
    pub deg10_cm10: f64,
    /// Rotation within 5° (translation within 100 cm, as the release).
    #[serde(rename = "5deg")]
    pub deg5: f64,
    /// Rotation within 10° (translation within 100 cm).
    #[serde(rename = "10deg")]
    pub deg10: f64,
    /// Translation within 2 cm (any rotation).
    #[serde(rename = "2cm")]
    pub cm2: f64,
    /// Translation within 5 cm (any rotation).
    #[serde(rename = "5cm")]
    pub cm5: f64,
}

impl MetricSet {
    /// The twelve values in [`METRIC_NAMES`] order.
    pub fn values(&self) -> [f64; 12] {
        [
            self.iou25,
            self.iou50,
            self.iou75,
            self.deg5_cm2,
            self.deg5_cm5,
            self.deg10_cm2,
            self.deg10_cm5,
            self.deg10_cm10,
            self.deg5,
            self.deg10,
            self.cm2,
            self.cm5,
        ]
    }

    /// The set with the given values in [`METRIC_NAMES`] order.
    pub fn from_values(v: [f64; 12]) -> MetricSet {
        MetricSet {
            iou25: v[0],
            iou50: v[1],
            iou75: v[2],
            deg5_cm2: v[3],
            deg5_cm5: v[4],
            deg10_cm2: v[5],
            deg10_cm5: v[6],
            deg10_cm10: v[7],
            deg5: v[8],
            deg10: v[9],
            cm2: v[10],
            cm5: v[11],
        }
    }
}

/// How many objects of a category were scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClassCounts {
    /// Ground-truth objects.
    pub ground_truths: usize,
    /// Predictions taking part (negative scores excluded).
    pub predictions: usize,
}

/// The benchmark result: per category and the mean over the six, in percent.
///
/// Serializes as `{"mean": {...}, "per_class": {"bottle": {...}, ...}}`; the counts are
/// for the tables only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// The mean over all six categories (a category without ground truth counts as 0).
    pub mean: MetricSet,
    /// Every category, in class-id order.
    pub per_class: BTreeMap<Category, MetricSet>,
    /// Objects scored per category.
    #[serde(skip)]
    pub counts: BTreeMap<Category, ClassCounts>,
    /// Predictions left out for a negative or NaN score.
    #[serde(skip)]
    pub ignored_predictions: usize,
}

impl Metrics {
    /// Builds the result from per-category numbers; the mean is taken over the six.
    pub(crate) fn new(
        per_class: BTreeMap<Category, MetricSet>,
        counts: BTreeMap<Category, ClassCounts>,
        ignored_predictions: usize,
    ) -> Metrics {
        let mut sum = [0.0; 12];
        for set in per_class.values() {
            for (s, v) in sum.iter_mut().zip(set.values()) {
                *s += v;
            }
        }
        let mean = MetricSet::from_values(sum.map(|s| s / Category::ALL.len() as f64));
        Metrics {
            mean,
            per_class,
            counts,
            ignored_predictions,
        }
    }

    /// A plain-text table: one row per category, then the mean, then notes on
    /// categories without ground truth and ignored predictions.
    pub fn table(&self) -> String {
        let mut out = header("class", 7, true);
        for c in Category::ALL {
            let set = self.per_class.get(&c).copied().unwrap_or_default();
            let n = self.counts.get(&c).copied().unwrap_or_default();
            out += &row(c.name(), 7, &set, Some(n));
        }
        out += &row("mean", 7, &self.mean, None);
        let absent: Vec<&str> = Category::ALL
            .iter()
            .filter(|c| self.counts.get(c).is_none_or(|n| n.ground_truths == 0))
            .map(|c| c.name())
            .collect();
        if !absent.is_empty() {
            let _ = writeln!(
                out,
                "no ground truth for {}: counted as 0 in the mean",
                absent.join(", ")
            );
        }
        if self.ignored_predictions > 0 {
            let _ = writeln!(
                out,
                "predictions ignored for a negative score: {}",
                self.ignored_predictions
            );
        }
        out
    }
}

fn header(first: &str, width: usize, counts: bool) -> String {
    let mut s = format!("{first:<width$}");
    for h in HEADINGS {
        let _ = write!(s, " {h:>7}");
    }
    if counts {
        s += "    #gt  #pred";
    }
    s.push('\n');
    s
}

fn row(label: &str, width: usize, set: &MetricSet, counts: Option<ClassCounts>) -> String {
    let mut s = format!("{label:<width$}");
    for v in set.values() {
        let _ = write!(s, " {v:>7.1}");
    }
    if let Some(n) = counts {
        let _ = write!(s, " {:>6} {:>6}", n.ground_truths, n.predictions);
    }
    s.push('\n');
    s
}

/// A compact table of several results, one row of means each (e.g. the initial poses
/// and every refinement iteration).
pub fn table_rows(rows: &[(&str, &Metrics)]) -> String {
    let width = rows
        .iter()
        .map(|(l, _)| l.chars().count())
        .max()
        .unwrap_or(0)
        .max(7);
    let mut out = header("", width, false);
    for (label, m) in rows {
        out += &row(label, width, &m.mean, None);
    }
    out
}
