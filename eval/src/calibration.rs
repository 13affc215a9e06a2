//! Whether the map's fused probabilities can be trusted: the expected calibration error
//! (ECE) of the published class and condition probabilities against the truth, as model
//! v3's card defines it (15 equal-width confidence bins, top label).

use terraspec_ipc::map::{Cell, NO_CLASS};

use crate::map_copy::{MapCopy, TruthGrid};
use crate::score::{condition_matches, truth_of};

/// Equal-width confidence bins of the ECE.
pub const ECE_BINS: usize = 15;

/// The ECE of one head over the cells it was scored on.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Ece {
    /// Sum over bins of the bin's share of the cells times |accuracy − mean confidence|
    /// (NaN for no cells).
    pub ece: f64,
    /// Mean top-label confidence (NaN for no cells): above [`Self::accuracy`], the
    /// probabilities are overconfident; below, underconfident.
    pub confidence: f64,
    /// Share of the cells whose top label is right (NaN for no cells).
    pub accuracy: f64,
    /// Cells scored.
    pub cells: usize,
}

/// ECE of (top-label confidence, whether the top label is right) pairs.
pub fn expected_calibration_error(samples: impl IntoIterator<Item = (f64, bool)>) -> Ece {
    let mut bins = [(0usize, 0f64, 0usize); ECE_BINS]; // (count, sum of confidence, hits)
    for (confidence, hit) in samples {
        let b = ((confidence * ECE_BINS as f64) as usize).min(ECE_BINS - 1);
        bins[b].0 += 1;
        bins[b].1 += confidence;
        bins[b].2 += usize::from(hit);
    }
    let cells: usize = bins.iter().map(|b| b.0).sum();
    if cells == 0 {
        return Ece { ece: f64::NAN, confidence: f64::NAN, accuracy: f64::NAN, cells };
    }
    let ece = bins
        .iter()
        .filter(|b| b.0 > 0)
        .map(|&(n, conf, hits)| n as f64 / cells as f64 * (hits as f64 / n as f64 - conf / n as f64).abs())
        .sum();
    let confidence = bins.iter().map(|b| b.1).sum::<f64>() / cells as f64;
    let accuracy = bins.iter().map(|b| b.2).sum::<usize>() as f64 / cells as f64;
    Ece { ece, confidence, accuracy, cells }
}

/// The top label of `probs` and its probability, after normalising them to sum to 1
/// (`None` when they sum to nothing).
fn top(probs: &[f32]) -> Option<(usize, f64)> {
    let total: f64 = probs.iter().map(|&p| f64::from(p.max(0.0))).sum();
    let (i, p) = probs.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    (total > 0.0).then(|| (i, f64::from(p.max(0.0)) / total))
}

/// (class, condition) ECE of the map's fused probabilities over the cells the camera saw:
/// the class over those whose truth is a trained class, the condition over those with a
/// condition distribution.
pub fn score_calibration(map: &MapCopy, truth: &TruthGrid) -> (Ece, Ece) {
    let classes = map.header.class_count as usize;
    let conditions = map.header.condition_count as usize;
    let seen = || map.cells.iter().enumerate().filter(|(_, c)| c.is_observed() && c.observations > 0);
    let class = seen().filter_map(|(i, c): (usize, &Cell)| {
        let t = truth_of(map, truth, i).filter(|t| t.class_id != NO_CLASS)?;
        let (label, p) = top(&c.class_probs[..classes])?;
        Some((p, label == usize::from(t.class_id)))
    });
    let class = expected_calibration_error(class);
    let condition = seen().filter_map(|(i, c): (usize, &Cell)| {
        let t = truth_of(map, truth, i)?;
        let (label, p) = top(&c.condition_probs[..conditions])?;
        Some((p, condition_matches(map, label as u8, t)?))
    });
    (class, expected_calibration_error(condition))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_calibrated_head_scores_near_zero_and_an_overconfident_one_its_gap() {
        // 70 % confident, right 7 times in 10: calibrated.
        let calibrated = (0..1000).map(|i| (0.7, i % 10 < 7));
        let e = expected_calibration_error(calibrated);
        assert!(e.ece < 1e-9 && e.cells == 1000, "{e:?}");
        assert!((e.confidence - 0.7).abs() < 1e-9 && (e.accuracy - 0.7).abs() < 1e-9, "{e:?}");
        // 95 % confident, right half the time: the gap is 0.45, and it is overconfidence.
        let over = expected_calibration_error((0..1000).map(|i| (0.95, i % 2 == 0)));
        assert!((over.ece - 0.45).abs() < 1e-9, "{over:?}");
        assert!((over.confidence - 0.95).abs() < 1e-9 && (over.accuracy - 0.5).abs() < 1e-9, "{over:?}");
        // Two bins weigh by their share: 0.2 off on 1/4 of the cells, exact on the rest.
        let mixed = (0..400).map(|i| if i < 100 { (0.9, i < 70) } else { (0.5, i % 2 == 0) });
        assert!((expected_calibration_error(mixed).ece - 0.25 * 0.2).abs() < 1e-9);
        let empty = expected_calibration_error(std::iter::empty());
        assert!(empty.ece.is_nan() && empty.confidence.is_nan() && empty.accuracy.is_nan());
    }

    #[test]
    fn the_top_label_is_normalised_and_an_empty_distribution_has_none() {
        let (label, p) = top(&[0.2, 0.6, 0.2]).expect("a top label");
        assert!(label == 1 && (p - 0.6).abs() < 1e-6, "{label} {p}");
        assert_eq!(top(&[1.0, 3.0]), Some((1, 0.75)));
        assert_eq!(top(&[0.0, 0.0]), None);
    }
}
