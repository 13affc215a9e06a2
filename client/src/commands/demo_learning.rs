//! The friction learner's figures of a demo run: the seen-only cells' friction error every
//! 10 s of driving (the learning curve), the class-keyed correction's error on the same
//! cells (its shadow, from the daemon's final map), and the offline ceilings of predicting
//! those cells' friction from the driven cells' measured friction by appearance (k nearest
//! neighbours, and a Bayesian linear regression fitted once on the final map).

use std::collections::{HashMap, HashSet};
use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;
use serde::Serialize;
use terraspec_core::config::raw::RawLearner;
use terraspec_eval::{score_friction, MapCopy, TruthGrid};
use terraspec_ipc::map::provenance;
use terraspec_ipc::truth::TruthCell;
use terraspec_map::learner::posterior::Posterior;
use terraspecd::Daemon;

use super::render::{draw_error, draw_series_labels, register_font, FONT};

/// Neighbours the k-NN ceiling averages.
const KNN: usize = 5;
/// The learning curve's period (s).
pub const CURVE_PERIOD_S: f64 = 10.0;

/// What the daemon's map knew of one world cell at the end of the run.
#[derive(Debug, Clone)]
pub struct FinalCell {
    /// The model's fused friction.
    pub model: f32,
    /// The friction the class-keyed correction gives it (with its measured friction where
    /// the wheels drove): what it would publish without the learner.
    pub class_keyed: f32,
    /// The friction its contacts measured, where they did.
    pub measured: Option<f32>,
    /// Its projected appearance, where the model has an embedding and the learner runs.
    pub appearance: Option<Vec<f32>>,
    /// The condition its head's fused probabilities alone give (the condition estimator's
    /// shadow), where it has any.
    pub head_condition: Option<u8>,
}

/// The final map's cells by world cell.
pub type FinalCells = HashMap<(i64, i64), FinalCell>;

/// Every observed cell of `daemon`'s map.
pub fn final_cells(daemon: &Daemon) -> FinalCells {
    let map = daemon.map();
    let now = map.stamp_ns;
    let mut out = HashMap::new();
    for (slot, state) in map.states().iter().enumerate().filter(|(_, s)| s.is_observed()) {
        let cell = FinalCell {
            model: state.friction_mean,
            class_keyed: map.class_keyed_friction(slot, now, daemon.params()).mean,
            measured: (state.measurements > 0).then_some(state.measured_mean),
            appearance: map.learned().and_then(|l| l.appearance(slot)).map(<[f32]>::to_vec),
            head_condition: head_condition(state),
        };
        out.insert(map.window().world_of_slot(slot), cell);
    }
    out
}

/// The argmax of a cell's fused head condition probabilities, if it has any.
fn head_condition(state: &terraspec_map::cell::CellState) -> Option<u8> {
    let (_, probs) = state.probabilities();
    (probs.iter().sum::<f32>() > 0.0).then(|| terraspec_core::probs::argmax(&probs).0 as u8)
}

/// One point of the learning curve.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CurvePoint {
    /// Seconds since the first map.
    pub t_s: f64,
    /// Friction MAE over the seen-only cells of driven classes (null before any).
    pub mae: Option<f64>,
    /// ±2σ coverage over the same cells.
    pub coverage_2sigma: Option<f64>,
    /// Cells scored.
    pub cells: usize,
}

/// The classes (by truth) of the observed cells the wheels drove over.
pub fn driven_classes(map: &MapCopy, truth: &TruthGrid, driven: &HashSet<(i64, i64)>) -> HashSet<u8> {
    let mut classes = HashSet::new();
    score_friction(map, truth, |_, cell, t| {
        if driven.contains(&cell) {
            classes.insert(t.class_id);
        }
        false
    });
    classes
}

/// A seen-only cell: observed by the camera, never driven, of a class some driven cell has.
pub fn is_seen_only(
    map: &MapCopy,
    index: usize,
    cell: (i64, i64),
    t: &TruthCell,
    driven: &HashSet<(i64, i64)>,
    classes: &HashSet<u8>,
) -> bool {
    !driven.contains(&cell) && classes.contains(&t.class_id) && map.cells[index].provenance & provenance::SEEN != 0
}

/// The learning curve's point of `map` at `t_s`.
pub fn curve_point(map: &MapCopy, truth: &TruthGrid, driven: &HashSet<(i64, i64)>, t_s: f64) -> CurvePoint {
    let classes = driven_classes(map, truth, driven);
    let s = score_friction(map, truth, |i, cell, t| is_seen_only(map, i, cell, t, driven, &classes));
    let finite = |v: f64| v.is_finite().then_some(v);
    CurvePoint { t_s, mae: finite(s.mae), coverage_2sigma: finite(s.coverage_2sigma), cells: s.cells }
}

/// The learner's figures against its shadow and the offline ceilings.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct LearningFigures {
    /// The class-keyed correction's friction MAE over the seen-only cells.
    pub class_keyed: Option<f64>,
    /// k-NN (k = 5) on appearance from the driven cells' measured friction, same cells.
    pub ceiling_knn: Option<f64>,
    /// A Bayesian linear regression on appearance fitted once on the driven cells, same
    /// cells, with the learner's prior and noise.
    pub ceiling_blr: Option<f64>,
    /// Seen-only cells the ceilings scored (those with an appearance).
    pub ceiling_cells: usize,
    /// Driven cells with a measured friction and an appearance the ceilings learned from.
    pub ceiling_driven: usize,
}

/// The figures of the final map `map` (as planners last saw it) and the daemon's `cells`.
pub fn figures(
    map: &MapCopy,
    truth: &TruthGrid,
    driven: &HashSet<(i64, i64)>,
    cells: &FinalCells,
    learner: &RawLearner,
) -> LearningFigures {
    let classes = driven_classes(map, truth, driven);
    let mut shadow = (0.0, 0usize);
    let mut queries: Vec<(&FinalCell, f32)> = Vec::new();
    score_friction(map, truth, |i, cell, t| {
        if let Some(c) = cells.get(&cell).filter(|_| is_seen_only(map, i, cell, t, driven, &classes)) {
            shadow = (shadow.0 + f64::from((c.class_keyed - t.friction).abs()), shadow.1 + 1);
            if c.appearance.is_some() {
                queries.push((c, t.friction));
            }
        }
        false
    });
    let labelled: Vec<(&FinalCell, f32)> = driven
        .iter()
        .filter_map(|d| cells.get(d))
        .filter(|c| c.appearance.is_some())
        .filter_map(|c| c.measured.map(|m| (c, m)))
        .collect();
    let mean = |(sum, n): (f64, usize)| (n > 0).then(|| sum / n as f64);
    let (knn, blr) = if labelled.is_empty() || queries.is_empty() {
        (None, None)
    } else {
        let scale = Standardised::over(labelled.iter().chain(&queries).map(|(c, _)| c));
        (Some(knn_mae(&labelled, &queries, &scale)), Some(blr_mae(&labelled, &queries, &scale, learner)))
    };
    LearningFigures {
        class_keyed: mean(shadow),
        ceiling_knn: knn,
        ceiling_blr: blr,
        ceiling_cells: queries.len(),
        ceiling_driven: labelled.len(),
    }
}

/// Per-dimension mean and std of appearances.
struct Standardised {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
}

impl Standardised {
    fn over<'a>(cells: impl Iterator<Item = &'a &'a FinalCell> + Clone) -> Standardised {
        let rows: Vec<&[f32]> = cells.filter_map(|c| c.appearance.as_deref()).collect();
        let dim = rows.first().map_or(0, |r| r.len());
        let n = rows.len().max(1) as f32;
        let mean: Vec<f32> = (0..dim).map(|d| rows.iter().map(|r| r[d]).sum::<f32>() / n).collect();
        let inv_std = (0..dim)
            .map(|d| {
                let var = rows.iter().map(|r| (r[d] - mean[d]).powi(2)).sum::<f32>() / n;
                1.0 / var.sqrt().max(1e-6)
            })
            .collect();
        Standardised { mean, inv_std }
    }

    fn apply(&self, z: &[f32]) -> Vec<f32> {
        z.iter().zip(&self.mean).zip(&self.inv_std).map(|((v, m), s)| (v - m) * s).collect()
    }
}

/// MAE over `queries` of the mean measured friction of each one's [`KNN`] nearest
/// `labelled` cells by standardised appearance.
fn knn_mae(labelled: &[(&FinalCell, f32)], queries: &[(&FinalCell, f32)], scale: &Standardised) -> f64 {
    let points: Vec<(Vec<f32>, f32)> =
        labelled.iter().filter_map(|(c, y)| c.appearance.as_deref().map(|z| (scale.apply(z), *y))).collect();
    let mut total = 0.0;
    for (c, truth) in queries {
        let q = scale.apply(c.appearance.as_deref().unwrap_or_default());
        let mut dist: Vec<(f32, f32)> =
            points.iter().map(|(p, y)| (p.iter().zip(&q).map(|(a, b)| (a - b).powi(2)).sum(), *y)).collect();
        let k = KNN.min(dist.len());
        dist.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
        let predicted = dist[..k].iter().map(|d| d.1).sum::<f32>() / k as f32;
        total += f64::from((predicted - truth).abs());
    }
    total / queries.len() as f64
}

/// MAE over `queries` of a Bayesian linear regression of (measured − model) on
/// [standardised appearance, 1], fitted on `labelled` with the learner's prior and noise.
fn blr_mae(
    labelled: &[(&FinalCell, f32)],
    queries: &[(&FinalCell, f32)],
    scale: &Standardised,
    learner: &RawLearner,
) -> f64 {
    let features = |c: &FinalCell| {
        let mut psi = scale.apply(c.appearance.as_deref().unwrap_or_default());
        psi.push(1.0);
        psi
    };
    let dim = scale.mean.len() + 1;
    let prior_var = learner.prior_std.powi(2) / (dim as f64 + 1.0);
    let mut fit = Posterior::new(&vec![prior_var; dim], learner.noise_std.powi(2));
    for (c, y) in labelled {
        fit.add(&features(c), f64::from(y - c.model), 1.0);
    }
    fit.solve();
    let total: f64 = queries
        .iter()
        .map(|(c, truth)| {
            let (residual, _) = fit.predict(&features(c));
            (f64::from(c.model) + residual - f64::from(*truth)).abs()
        })
        .sum();
    total / queries.len() as f64
}

/// Draws the learning curve (seen-only friction MAE per 10 s) to a PNG at `path`.
pub fn draw_curve(points: &[CurvePoint], class_keyed: Option<f64>, path: &Path) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (720, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let t1 = points.iter().map(|p| p.t_s).fold(CURVE_PERIOD_S, f64::max);
    let top = points.iter().filter_map(|p| p.mae).chain(class_keyed).fold(0.1, f64::max) * 1.15;
    let mut chart = ChartBuilder::on(&root)
        .caption("friction error of cells only seen, as the robot drives", (FONT, 18))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t1, 0.0..top)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc("time driven (s)")
        .y_desc("MAE, seen-only cells")
        .label_style((FONT, 13))
        .draw()
        .map_err(draw_error)?;
    let line: Vec<(f64, f64)> = points.iter().filter_map(|p| p.mae.map(|m| (p.t_s, m))).collect();
    let learned = RGBColor(0x00, 0x9E, 0x73).stroke_width(3);
    chart
        .draw_series(LineSeries::new(line.clone(), learned))
        .map_err(draw_error)?
        .label("published (with the learner where it knows more)")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], learned));
    chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, learned.filled()))).map_err(draw_error)?;
    if let Some(k) = class_keyed {
        let style = RGBColor(0x00, 0x72, 0xB2).stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new([(0.0, k), (t1, k)], 8, 5, style))
            .map_err(draw_error)?
            .label("class-keyed correction, final map")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], style));
    }
    draw_series_labels(&mut chart, SeriesLabelPosition::UpperRight, 13)?;
    root.present().map_err(draw_error)?;
    Ok(())
}
