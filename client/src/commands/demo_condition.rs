//! The condition estimator's figures of a demo run: the published condition's accuracy and
//! confusion, its shadow (the head's fused probabilities alone, on the same cells, from
//! the daemon's final map), and the condition map beside the truth as a PNG.

use std::path::Path;

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use serde::Serialize;
use terraspec_eval::{score_conditions, ConditionScore, MapCopy, TruthGrid, TRUTH_CONDITIONS};
use terraspec_ipc::map::NO_CONDITION;

use super::demo_learning::FinalCells;

/// Pixels per map cell in the condition PNG.
const SCALE: u32 = 4;
/// Pixels between its two panels.
const GAP: u32 = 8;

/// The published conditions and the head's alone, scored on the same cells.
#[derive(Debug, Clone, Serialize)]
pub struct ConditionFigures {
    /// The published condition (the estimator's, or the head's while it is off).
    pub published: ConditionScore,
    /// The argmax of the published probabilities on every observed cell that has any,
    /// decided or not.
    pub all_cells: ConditionScore,
    /// The head's fused probabilities alone.
    pub head_only: ConditionScore,
    /// The published condition on the cells observed again since the rain started, and on
    /// those last observed before it; `None` without rain.
    pub by_rain: Option<(ConditionScore, ConditionScore)>,
}

/// Scores the final map's published conditions and the head's alone (from `cells`) over
/// the observed cells both have; the published ones split at `rain_ns` too (0: no rain).
pub fn condition_figures(map: &MapCopy, truth: &TruthGrid, cells: &FinalCells, rain_ns: u64) -> ConditionFigures {
    let head = |i: usize| cells.get(&map.world_cell(i)).and_then(|c| c.head_condition);
    let both = |i: usize| head(i).is_some() && map.cells[i].condition_id != NO_CONDITION;
    let split = |after: bool| {
        score_conditions(map, truth, |i| {
            (both(i) && (map.cells[i].last_observed_ns > rain_ns) == after).then_some(map.cells[i].condition_id)
        })
    };
    ConditionFigures {
        by_rain: (rain_ns != 0).then(|| (split(true), split(false))),
        published: score_conditions(map, truth, |i| both(i).then_some(map.cells[i].condition_id)),
        all_cells: score_conditions(map, truth, |i| {
            let probs = &map.cells[i].condition_probs;
            (probs.iter().sum::<f32>() > 0.0).then(|| terraspec_core::probs::argmax(probs).0 as u8)
        }),
        head_only: score_conditions(map, truth, |i| head(i).filter(|_| both(i))),
    }
}

/// The colour of a condition by name.
fn colour(name: &str) -> Rgb<u8> {
    match name {
        "dry" => Rgb([196, 164, 108]),
        "wet" => Rgb([40, 92, 200]),
        "icy" => Rgb([225, 240, 255]),
        _ => Rgb([150, 60, 150]),
    }
}

/// Draws the map's published condition (left) beside the truth's condition on the same
/// observed cells (right), rows north up; unobserved cells dark.
pub fn draw_conditions(map: &MapCopy, truth: &TruthGrid, path: &Path) -> Result<()> {
    let (w, h) = (map.header.width, map.header.height);
    let mut image = RgbImage::from_pixel(2 * w * SCALE + GAP, h * SCALE, Rgb([24, 24, 24]));
    for (i, cell) in map.cells.iter().enumerate().filter(|(_, c)| c.is_observed()) {
        let (x, y) = map.header.cell_centre(i);
        let Some(t) = truth.header.cell_index(x, y).and_then(|j| truth.cells.get(j)) else { continue };
        let (col, row) = map.header.window_cell(i);
        let published =
            (cell.condition_id != NO_CONDITION).then(|| map.header.condition_name(cell.condition_id.into()));
        let truth_name = TRUTH_CONDITIONS.get(usize::from(t.condition)).copied().unwrap_or("?");
        for (panel, name) in [(0, published), (1, Some(truth_name))] {
            let Some(name) = name else { continue };
            let x0 = panel * (w * SCALE + GAP) + col as u32 * SCALE;
            let y0 = (h - 1 - row as u32) * SCALE;
            for dy in 0..SCALE {
                for dx in 0..SCALE {
                    image.put_pixel(x0 + dx, y0 + dy, colour(name));
                }
            }
        }
    }
    image.save(path).with_context(|| format!("cannot write {}", path.display()))
}
