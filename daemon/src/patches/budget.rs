//! How many cells a frame may send through the model, adapted to what cells cost.
//!
//! With `schedule.latency-target-ms = T > 0`, the budget follows the measured costs of the
//! last frames (exponentially weighted): a per-cell part (warping, inference, fusion) and a
//! fixed part (projection, ranking, publishing), so that fixed + budget × per-cell stays
//! near T. A faster execution provider buys more cells per frame, a slower machine or a
//! busy core fewer. With T = 0 the budget is `schedule.budget-cells`, fixed.

use std::time::Duration;

/// Weight of the newest frame in the running cost estimates: about the last 4 frames.
const SMOOTHING: f64 = 0.25;

/// The adaptive cell budget.
#[derive(Debug, Clone, PartialEq)]
pub struct CellBudget {
    target_us: f64,
    max: usize,
    per_cell_us: Option<f64>,
    fixed_us: Option<f64>,
    current: usize,
}

impl CellBudget {
    /// Starts at `start` cells; adapts within 1..=`max` toward `target` (`None`: fixed).
    pub fn new(start: usize, max: usize, target: Option<Duration>) -> CellBudget {
        let target_us = target.map_or(0.0, |t| t.as_secs_f64() * 1e6);
        CellBudget { target_us, max, per_cell_us: None, fixed_us: None, current: start.min(max) }
    }

    /// Cells the next frame may run.
    pub fn cells(&self) -> usize {
        self.current
    }

    /// Records a frame that ran `cells` cells in `per_cell_work_us` of per-cell work and
    /// `fixed_us` of the rest, and sets the next budget.
    pub fn record(&mut self, cells: usize, per_cell_work_us: f64, fixed_us: f64) {
        if self.target_us <= 0.0 || cells == 0 || !per_cell_work_us.is_finite() || !fixed_us.is_finite() {
            return;
        }
        let smooth = |old: Option<f64>, new: f64| Some(old.map_or(new, |o| o + SMOOTHING * (new - o)));
        self.per_cell_us = smooth(self.per_cell_us, per_cell_work_us / cells as f64);
        self.fixed_us = smooth(self.fixed_us, fixed_us);
        let (per_cell, fixed) = (self.per_cell_us.unwrap_or(1.0).max(1e-3), self.fixed_us.unwrap_or(0.0));
        let affordable = ((self.target_us - fixed) / per_cell).floor();
        self.current = (affordable.max(1.0) as usize).min(self.max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fixed_budget_never_moves() {
        let mut b = CellBudget::new(48, 256, None);
        b.record(48, 48_000.0, 5_000.0);
        assert_eq!(b.cells(), 48);
    }

    #[test]
    fn the_budget_settles_where_the_frame_meets_its_target() {
        // 200 µs a cell and 4 ms fixed: a 40 ms target affords 180 cells.
        let mut b = CellBudget::new(48, 1000, Some(Duration::from_millis(40)));
        for _ in 0..40 {
            let n = b.cells();
            b.record(n, n as f64 * 200.0, 4_000.0);
        }
        assert_eq!(b.cells(), 180);
        // The provider gets 4× slower: the budget follows within a few frames.
        for _ in 0..20 {
            let n = b.cells();
            b.record(n, n as f64 * 800.0, 4_000.0);
        }
        assert_eq!(b.cells(), 45);
    }

    #[test]
    fn the_budget_stays_within_one_and_the_maximum() {
        let mut b = CellBudget::new(48, 64, Some(Duration::from_millis(40)));
        b.record(10, 10.0, 0.0);
        assert_eq!(b.cells(), 64);
        b.record(10, 1e9, 1e9);
        assert_eq!(b.cells(), 1);
    }
}
