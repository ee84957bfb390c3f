//! Is the published fit a useful confidence? On a replayed bag with ground truth
//! (ground-truth ids equal to detection ids, as `georef synth` writes them): each
//! refined detection's fit inlier fraction beside its true errors, and the NOCS metrics
//! with predictions ranked by the fit instead of the detector score.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use super::bag::{stamp_id, BagEvalError};
use super::detections::{ground_truth_from_array, predictions_from_array};
use super::{rotation_error_deg, translation_error_cm, FrameEval};
use crate::bag::BagReader;
use crate::frame::{TOPIC_GROUND_TRUTH, TOPIC_REFINED, TOPIC_STATUS};
use crate::geometry::Category;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::RefinementStatus;
use crate::msgs::vision_msgs::Detection3DArray;

/// One refined detection with its ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    /// Its category.
    pub category: Category,
    /// The detector's score.
    pub score: f64,
    /// The published fit inlier fraction.
    pub fit: f64,
    /// The published mean distance of the observed points to the prior (m).
    pub fit_distance_m: f64,
    /// Rotation error of the refined pose (degrees; about the y axis for symmetric cases).
    pub rotation_error_deg: f64,
    /// Translation error of the refined pose (cm).
    pub translation_error_cm: f64,
}

/// A replayed bag's refined detections, scored.
#[derive(Debug, Clone, PartialEq)]
pub struct Confidence {
    /// Every refined detection that has a ground truth of the same id.
    pub scored: Vec<Scored>,
    /// The frames with the detector's scores.
    pub by_score: Vec<FrameEval>,
    /// The same frames with each prediction's score replaced by its fit.
    pub by_fit: Vec<FrameEval>,
}

#[derive(Default)]
struct Stamp {
    gt: Option<Detection3DArray>,
    refined: Detection3DArray,
    fits: HashMap<String, (f64, f64)>,
}

/// Reads the refined detections, statuses and ground truth of a replayed bag.
pub fn confidence_from_bag(path: &Path) -> Result<Confidence, BagEvalError> {
    let mut stamps: BTreeMap<Time, Stamp> = BTreeMap::new();
    for message in BagReader::open(path)? {
        let Ok(message) = message else { break };
        match message.topic() {
            TOPIC_STATUS => {
                let s: RefinementStatus = message.decode()?;
                if s.code == 0 {
                    let e = stamps.entry(s.header.stamp).or_default();
                    e.fits.insert(s.id, (s.fit_inlier_fraction, s.fit_mean_distance_m));
                }
            }
            TOPIC_REFINED => {
                let a: Detection3DArray = message.decode()?;
                stamps.entry(a.header.stamp).or_default().refined.detections.extend(a.detections);
            }
            TOPIC_GROUND_TRUTH => {
                let a: Detection3DArray = message.decode()?;
                let stamp = a.header.stamp;
                stamps.entry(stamp).or_default().gt = Some(a);
            }
            _ => {}
        }
    }
    let mut out = Confidence { scored: vec![], by_score: vec![], by_fit: vec![] };
    for (stamp, s) in &stamps {
        let Some(gt) = &s.gt else { continue };
        let frame_error = |what, e| BagEvalError::Frame { frame: stamp_id(stamp), what, source: e };
        let truth = ground_truth_from_array(gt).map_err(|e| frame_error("ground truth", e))?;
        let preds = predictions_from_array(&s.refined).map_err(|e| frame_error("predictions", e))?;
        let mut refit = preds.clone();
        for ((d, p), r) in s.refined.detections.iter().zip(&preds).zip(&mut refit) {
            let (fit, dist) = s.fits.get(&d.id).copied().unwrap_or((0.0, 0.0));
            r.score = fit;
            let Some(k) = gt.detections.iter().position(|g| g.id == d.id) else { continue };
            let g = &truth[k];
            let symmetric = g.category.is_y_symmetric() || (g.category == Category::Mug && !g.handle_visible);
            out.scored.push(Scored {
                category: p.category,
                score: p.score,
                fit,
                fit_distance_m: dist,
                rotation_error_deg: rotation_error_deg(&p.pose.rotation, &g.pose.rotation, symmetric),
                translation_error_cm: translation_error_cm(&p.pose.translation, &g.pose.translation),
            });
        }
        out.by_score.push(FrameEval { id: stamp_id(stamp), gt: truth.clone(), pred: preds });
        out.by_fit.push(FrameEval { id: stamp_id(stamp), gt: truth, pred: refit });
    }
    Ok(out)
}

/// Spearman's rank correlation of two equally long samples (ties take their mean
/// rank); `NaN` below two samples or without spread.
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    fn ranks(v: &[f64]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            for &k in &idx[i..=j] {
                r[k] = (i + j) as f64 / 2.0;
            }
            i = j + 1;
        }
        r
    }
    let n = a.len().min(b.len());
    if n < 2 {
        return f64::NAN;
    }
    let (ra, rb) = (ranks(&a[..n]), ranks(&b[..n]));
    let mean = (n - 1) as f64 / 2.0;
    let (mut cov, mut va, mut vb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        cov += (x - mean) * (y - mean);
        va += (x - mean).powi(2);
        vb += (y - mean).powi(2);
    }
    cov / (va * vb).sqrt()
}

#[cfg(test)]
mod tests {
    use super::spearman;

    #[test]
    fn spearman_of_monotone_and_reversed_samples() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!((spearman(&a, &[10.0, 20.0, 35.0, 100.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&a, &[4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert!(spearman(&a, &[1.0, 1.0, 1.0, 1.0]).is_nan());
        assert!((spearman(&[1.0, 1.0, 2.0], &[1.0, 1.0, 2.0]) - 1.0).abs() < 1e-12);
    }
}
