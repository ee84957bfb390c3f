//! VOC-style average precision, as the release's `compute_ap_from_matches_scores`.

use std::cmp::Ordering;

/// One prediction's outcome at one threshold: its score and whether it matched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ranked {
    /// The detector's confidence.
    pub score: f64,
    /// Whether the prediction took a ground truth.
    pub matched: bool,
}

/// The order in which the release ranks predictions: score descending, and among equal
/// scores the later one first (what `argsort(scores)[::-1]` gives with a stable sort).
pub(crate) fn by_score_desc(scores: &[f64], a: usize, b: usize) -> Ordering {
    scores[b].total_cmp(&scores[a]).then(b.cmp(&a))
}

/// Average precision in [0, 1] of ranked predictions against `num_gt` ground truths.
///
/// Predictions are sorted by descending score; precision and recall are taken after
/// each one, padded with (recall 0, precision 0) in front and (recall 1, precision 0)
/// behind; precision is replaced by its running maximum from the right (the monotone
/// envelope) and summed over the recall steps, weighted by each step's width.
///
/// With no ground truth the release divides by zero (0 with no prediction, NaN with
/// some); here both give 0, since no prediction can be right.
pub fn average_precision(ranked: &[Ranked], num_gt: usize) -> f64 {
    if num_gt == 0 || ranked.is_empty() {
        return 0.0;
    }
    let scores: Vec<f64> = ranked.iter().map(|r| r.score).collect();
    let mut order: Vec<usize> = (0..ranked.len()).collect();
    order.sort_by(|&a, &b| by_score_desc(&scores, a, b));

    let n = ranked.len();
    let mut precision = Vec::with_capacity(n + 2);
    let mut recall = Vec::with_capacity(n + 2);
    precision.push(0.0);
    recall.push(0.0);
    let mut hits = 0usize;
    for (k, &i) in order.iter().enumerate() {
        hits += usize::from(ranked[i].matched);
        precision.push(hits as f64 / (k + 1) as f64);
        recall.push(hits as f64 / num_gt as f64);
    }
    precision.push(0.0);
    recall.push(1.0);

    for k in (0..precision.len() - 1).rev() {
        precision[k] = precision[k].max(precision[k + 1]);
    }
    (1..recall.len())
        .filter(|&k| recall[k] != recall[k - 1])
        .map(|k| (recall[k] - recall[k - 1]) * precision[k])
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(score: f64, matched: bool) -> Ranked {
        Ranked { score, matched }
    }

    #[test]
    fn hand_made_ranking() {
        // Sorted: TP(0.9) FP(0.8) TP(0.7) against 3 ground truths.
        // precision 1, 1/2, 2/3; recall 1/3, 1/3, 2/3; envelope 1, 2/3, 2/3.
        // AP = 1/3·1 + 1/3·2/3 + 1/3·0 = 5/9.
        let ranked = [r(0.7, true), r(0.9, true), r(0.8, false)];
        assert!((average_precision(&ranked, 3) - 5.0 / 9.0).abs() < 1e-12);
    }

    #[test]
    fn false_positive_first_halves_the_precision() {
        // FP(0.9) TP(0.5), one gt: precision 0, 1/2; envelope 1/2 at the only step.
        let ranked = [r(0.5, true), r(0.9, false)];
        assert!((average_precision(&ranked, 1) - 0.5).abs() < 1e-12);
        // A trailing false positive costs nothing.
        let ranked = [r(0.9, true), r(0.5, false)];
        assert!((average_precision(&ranked, 1) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn precision_envelope_lifts_earlier_steps() {
        // TP FP FP TP TP, 3 gts: precision 1, 1/2, 1/3, 1/2, 3/5; envelope 1, 3/5, 3/5,
        // 3/5, 3/5; recall steps at 1, 4, 5, each 1/3 wide: AP = (1 + 3/5 + 3/5)/3 = 11/15
        // (without the envelope it would be (1 + 1/2 + 3/5)/3 = 7/10).
        let ranked = [
            r(0.9, true),
            r(0.8, false),
            r(0.7, false),
            r(0.6, true),
            r(0.5, true),
        ];
        assert!((average_precision(&ranked, 3) - 11.0 / 15.0).abs() < 1e-12);
    }

    #[test]
    fn empty_cases_are_zero() {
        assert_eq!(average_precision(&[], 4), 0.0);
        assert_eq!(average_precision(&[r(0.9, false)], 0), 0.0);
        assert_eq!(average_precision(&[r(0.9, false), r(0.3, false)], 2), 0.0);
    }

    #[test]
    fn equal_scores_rank_the_later_prediction_first() {
        // Both 0.5: the later (a false positive) ranks first, so AP = 1/2, not 1.
        let ranked = [r(0.5, true), r(0.5, false)];
        assert!((average_precision(&ranked, 1) - 0.5).abs() < 1e-12);
    }
}
