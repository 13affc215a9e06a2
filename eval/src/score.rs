//! Scores of a map against ground truth: class, condition and friction accuracy, the
//! no-fusion baseline, and novelty on ground no model was trained on.

use terraspec_ipc::map::{cell_flags, provenance, NO_CLASS, NO_CONDITION};
use terraspec_ipc::truth::TruthCell;

use crate::map_copy::{MapCopy, TruthGrid};

/// How well a map matches the truth over its observed cells.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Score {
    /// Fraction of scored cells with a class whose class matches the truth (NaN when none
    /// has one; a cell known only from wheel contacts has none). Cells of ground no model
    /// was trained on (truth `NO_CLASS`) have no right class and are left out.
    pub class_accuracy: f64,
    /// Mean absolute friction error over scored cells (NaN when none were scored).
    pub friction_mae: f64,
    /// Fraction of scored cells whose friction is within 2 reported std of the truth.
    pub friction_coverage_2sigma: f64,
    /// Fraction of scored cells with a condition whose condition matches the truth's (NaN
    /// while the model has no condition head or no cell has a condition).
    pub condition_accuracy: f64,
    /// Observed map cells whose centre falls inside the truth grid.
    pub cells_scored: usize,
}

/// Friction error of a set of cells.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrictionScore {
    /// Mean absolute error (NaN for no cells).
    pub mae: f64,
    /// Fraction within 2 reported std of the truth (NaN for no cells).
    pub coverage_2sigma: f64,
    /// Cells scored.
    pub cells: usize,
}

/// Map cell `i`'s truth, if its centre lies inside the truth grid.
pub(crate) fn truth_of<'a>(map: &MapCopy, truth: &'a TruthGrid, i: usize) -> Option<&'a TruthCell> {
    let (x, y) = map.header.cell_centre(i);
    truth.header.cell_index(x, y).and_then(|j| truth.cells.get(j))
}

/// Friction error over the observed cells `keep` selects (by index and world cell).
pub fn score_friction(
    map: &MapCopy,
    truth: &TruthGrid,
    mut keep: impl FnMut(usize, (i64, i64), &TruthCell) -> bool,
) -> FrictionScore {
    let (mut n, mut abs, mut covered) = (0usize, 0f64, 0usize);
    for (i, cell) in map.cells.iter().enumerate().filter(|(_, c)| c.is_observed()) {
        let Some(t) = truth_of(map, truth, i) else { continue };
        if !keep(i, map.world_cell(i), t) {
            continue;
        }
        let err = (cell.friction_mean - t.friction).abs();
        n += 1;
        abs += f64::from(err);
        covered += usize::from(err <= 2.0 * cell.friction_std);
    }
    let ratio = |v: f64| if n == 0 { f64::NAN } else { v / n as f64 };
    FrictionScore { mae: ratio(abs), coverage_2sigma: ratio(covered as f64), cells: n }
}

/// Class accuracy and friction MAE of a baseline that publishes each cell's latest view
/// unfused, over the observed map cells `view_of` has a view for (class id, friction).
pub fn score_latest_views(
    map: &MapCopy,
    truth: &TruthGrid,
    view_of: impl Fn((i64, i64)) -> Option<(u8, f32)>,
) -> BaselineScore {
    let (mut n, mut classified, mut correct, mut abs) = (0usize, 0usize, 0usize, 0f64);
    for (i, _) in map.cells.iter().enumerate().filter(|(_, c)| c.is_observed()) {
        let Some(t) = truth_of(map, truth, i) else { continue };
        let Some((class_id, friction)) = view_of(map.world_cell(i)) else { continue };
        n += 1;
        if t.class_id != NO_CLASS {
            classified += 1;
            correct += usize::from(class_id == t.class_id);
        }
        abs += f64::from((friction - t.friction).abs());
    }
    let ratio = |v: f64, n: usize| if n == 0 { f64::NAN } else { v / n as f64 };
    BaselineScore { class_accuracy: ratio(correct as f64, classified), friction_mae: ratio(abs, n), cells: n }
}

/// What a no-fusion baseline scores ([`score_latest_views`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaselineScore {
    /// Fraction of scored cells of a trained class whose latest view's class matches the truth.
    pub class_accuracy: f64,
    /// Mean absolute friction error of the latest views.
    pub friction_mae: f64,
    /// Cells scored.
    pub cells: usize,
}

/// Compares each observed map cell with the truth cell at its centre.
pub fn score_map(map: &MapCopy, truth: &TruthGrid) -> Score {
    let (mut classified, mut correct) = (0usize, 0usize);
    let (mut with_condition, mut condition_correct) = (0usize, 0usize);
    for (i, cell) in map.cells.iter().enumerate().filter(|(_, c)| c.is_observed()) {
        let Some(t) = truth_of(map, truth, i) else { continue };
        if cell.class_id != NO_CLASS && t.class_id != NO_CLASS {
            classified += 1;
            correct += usize::from(cell.class_id == t.class_id);
        }
        if let Some(right) = condition_matches(map, cell.condition_id, t) {
            with_condition += 1;
            condition_correct += usize::from(right);
        }
    }
    let ratio = |v: usize, n: usize| if n == 0 { f64::NAN } else { v as f64 / n as f64 };
    let friction = score_friction(map, truth, |_, _, _| true);
    Score {
        class_accuracy: ratio(correct, classified),
        friction_mae: friction.mae,
        friction_coverage_2sigma: friction.coverage_2sigma,
        condition_accuracy: ratio(condition_correct, with_condition),
        cells_scored: friction.cells,
    }
}

/// How the map's novelty tells ground no model was trained on (truth `NO_CLASS`) from
/// trained ground, over the observed cells with a camera view.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NoveltyScore {
    /// Area under the ROC curve of the cells' novelty, unseen against trained ground
    /// (0.5: no better than chance; NaN without both kinds).
    pub auroc: f64,
    /// Fraction of unseen-ground cells flagged NOVEL.
    pub flagged_unseen: f64,
    /// Fraction of trained-ground cells flagged NOVEL.
    pub flagged_known: f64,
    /// Unseen-ground cells scored.
    pub cells_unseen: usize,
    /// Trained-ground cells scored.
    pub cells_known: usize,
}

/// Scores the observed, camera-seen cells' novelty against the truth's unseen ground.
pub fn score_novelty(map: &MapCopy, truth: &TruthGrid) -> NoveltyScore {
    let (mut known, mut unseen) = (Vec::new(), Vec::new());
    let (mut flagged_known, mut flagged_unseen) = (0usize, 0usize);
    for (i, cell) in map.cells.iter().enumerate() {
        if !cell.is_observed() || cell.provenance & provenance::SEEN == 0 {
            continue;
        }
        let Some(t) = truth_of(map, truth, i) else { continue };
        let novel = usize::from(cell.flags & cell_flags::NOVEL != 0);
        let (scores, flagged) =
            if t.class_id == NO_CLASS { (&mut unseen, &mut flagged_unseen) } else { (&mut known, &mut flagged_known) };
        scores.push(cell.novelty);
        *flagged += novel;
    }
    let ratio = |v: usize, n: usize| if n == 0 { f64::NAN } else { v as f64 / n as f64 };
    NoveltyScore {
        auroc: auroc(&known, &unseen),
        flagged_unseen: ratio(flagged_unseen, unseen.len()),
        flagged_known: ratio(flagged_known, known.len()),
        cells_unseen: unseen.len(),
        cells_known: known.len(),
    }
}

/// P(a positive's score > a negative's), ties counting half; NaN without both.
fn auroc(negatives: &[f32], positives: &[f32]) -> f64 {
    if negatives.is_empty() || positives.is_empty() {
        return f64::NAN;
    }
    let mut sorted = negatives.to_vec();
    sorted.sort_by(f32::total_cmp);
    let wins: f64 = positives
        .iter()
        .map(|p| {
            let below = sorted.partition_point(|n| n < p);
            let ties = sorted[below..].partition_point(|n| n <= p);
            below as f64 + 0.5 * ties as f64
        })
        .sum();
    wins / (negatives.len() as f64 * positives.len() as f64)
}

/// The truth's condition names, by [`terraspec_ipc::truth::condition`] value.
pub const TRUTH_CONDITIONS: [&str; 3] = ["dry", "wet", "icy"];

/// Whether condition `id` of `map`'s model names truth cell `t`'s condition (`None` for no
/// condition).
pub(crate) fn condition_matches(map: &MapCopy, id: u8, t: &TruthCell) -> Option<bool> {
    if id == NO_CONDITION || u32::from(id) >= map.header.condition_count {
        return None;
    }
    let name = map.header.condition_name(id.into());
    Some(TRUTH_CONDITIONS.get(usize::from(t.condition)) == Some(&name))
}

/// Condition accuracy over the observed map cells with a condition, of the condition
/// `id_of` gives each (by index; `None`: the cell is left out), and the confusion counts
/// (rows: the truth's condition; columns: the model's condition by index).
pub fn score_conditions(map: &MapCopy, truth: &TruthGrid, id_of: impl Fn(usize) -> Option<u8>) -> ConditionScore {
    let conditions = map.header.condition_count as usize;
    let mut confusion = vec![vec![0usize; conditions]; TRUTH_CONDITIONS.len()];
    let (mut n, mut right) = (0usize, 0usize);
    for i in (0..map.cells.len()).filter(|&i| map.cells[i].is_observed()) {
        let (Some(t), Some(id)) = (truth_of(map, truth, i), id_of(i)) else { continue };
        let Some(matches) = condition_matches(map, id, t) else { continue };
        n += 1;
        right += usize::from(matches);
        if let Some(row) = confusion.get_mut(usize::from(t.condition)) {
            row[usize::from(id)] += 1;
        }
    }
    ConditionScore { accuracy: if n == 0 { f64::NAN } else { right as f64 / n as f64 }, cells: n, confusion }
}

/// What [`score_conditions`] finds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ConditionScore {
    /// Fraction of scored cells whose condition matches the truth (NaN for none).
    pub accuracy: f64,
    /// Cells scored.
    pub cells: usize,
    /// Counts by truth condition (rows, [`TRUTH_CONDITIONS`]) and the model's condition.
    pub confusion: Vec<Vec<usize>>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_ipc::truth::TruthHeader;

    fn truth_like(map: &MapCopy) -> TruthGrid {
        let h = &map.header;
        let header = TruthHeader {
            resolution: h.resolution,
            origin_x: h.origin_x,
            origin_y: h.origin_y,
            width: h.width,
            height: h.height,
            ..Default::default()
        };
        let cells = map.cells.iter().map(|c| TruthCell {
            class_id: c.class_id,
            friction: c.friction_mean,
            ..Default::default()
        });
        TruthGrid { header, cells: cells.collect() }
    }

    #[test]
    fn score_map_is_perfect_against_its_own_truth() {
        let map = MapCopy::synthetic(8, 4, &["a", "b"], 4);
        let score = score_map(&map, &truth_like(&map));
        assert_eq!(score.cells_scored, 7 * 4, "the unobserved column is not scored");
        assert_eq!(score.class_accuracy, 1.0);
        assert_eq!(score.friction_mae, 0.0);
        assert!(score.condition_accuracy.is_nan(), "no condition head");
    }

    #[test]
    fn condition_accuracy_compares_by_name() {
        let mut map = MapCopy::synthetic(8, 4, &["a", "b"], 4);
        map.header.condition_count = 2;
        map.header.condition_names[0] = terraspec_ipc::encode_name("dry");
        map.header.condition_names[1] = terraspec_ipc::encode_name("wet");
        let mut truth = truth_like(&map);
        for (i, (cell, t)) in map.cells.iter_mut().zip(&mut truth.cells).enumerate() {
            cell.condition_id = (i % 2) as u8;
            t.condition =
                if i % 4 < 2 { terraspec_ipc::truth::condition::WET } else { terraspec_ipc::truth::condition::DRY };
        }
        // Each run of 4: map dry, wet, dry, wet against truth wet, wet, dry, dry: right for
        // the 2nd and 3rd. The first column (one "dry vs wet" per row) is unobserved, so 4
        // of the 7 scored cells per row are right.
        assert_eq!(score_map(&map, &truth).condition_accuracy, 4.0 / 7.0);
    }

    #[test]
    fn score_map_counts_wrong_classes_and_friction_error() {
        let map = MapCopy::synthetic(8, 4, &["a", "b"], 4);
        let mut truth = truth_like(&map);
        for t in truth.cells.iter_mut().step_by(2) {
            t.class_id = 9;
            t.friction += 0.5;
        }
        let score = score_map(&map, &truth);
        // Even indices (even columns, as the width is even) are wrong: of the 28 observed
        // cells, 12 sit on columns 2, 4 and 6.
        assert_eq!(score.cells_scored, 28);
        assert!((score.class_accuracy - 16.0 / 28.0).abs() < 1e-9);
        assert!((score.friction_mae - 0.5 * 12.0 / 28.0).abs() < 1e-6);
    }

    #[test]
    fn auroc_counts_wins_and_half_ties() {
        assert_eq!(auroc(&[0.1, 0.2], &[0.3, 0.4]), 1.0);
        assert_eq!(auroc(&[0.3, 0.4], &[0.1, 0.2]), 0.0);
        assert_eq!(auroc(&[0.5], &[0.5]), 0.5);
        assert!((auroc(&[0.1, 0.5], &[0.3]) - 0.5).abs() < 1e-12);
        assert!(auroc(&[], &[0.3]).is_nan());
    }

    #[test]
    fn unseen_ground_is_left_out_of_class_accuracy_and_scored_for_novelty() {
        let mut map = MapCopy::synthetic(8, 4, &["a", "b"], 4);
        let mut truth = truth_like(&map);
        // Half the cells are unseen ground; the map flags those and scores them higher.
        for (i, (c, t)) in map.cells.iter_mut().zip(&mut truth.cells).enumerate().filter(|(_, (c, _))| c.is_observed())
        {
            c.provenance |= provenance::SEEN;
            if i % 2 == 0 {
                t.class_id = NO_CLASS;
                (c.novelty, c.flags) = (0.995, c.flags | cell_flags::NOVEL);
                c.class_id ^= 1;
            } else {
                c.novelty = 0.5;
            }
        }
        let score = score_map(&map, &truth);
        assert_eq!(score.class_accuracy, 1.0, "a wrong class on unseen ground is not counted");
        let novelty = score_novelty(&map, &truth);
        assert_eq!((novelty.auroc, novelty.flagged_unseen, novelty.flagged_known), (1.0, 1.0, 0.0));
        assert_eq!(novelty.cells_unseen + novelty.cells_known, 7 * 4, "the unobserved column is not scored");
    }

    #[test]
    fn score_map_skips_cells_outside_the_truth_and_reports_nan_when_empty() {
        let map = MapCopy::synthetic(8, 4, &["a", "b"], 4);
        let mut truth = truth_like(&map);
        truth.header.origin_x += 100.0;
        let score = score_map(&map, &truth);
        assert_eq!(score.cells_scored, 0);
        assert!(score.class_accuracy.is_nan() && score.friction_mae.is_nan());
    }
}
