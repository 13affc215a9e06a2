//! The conditions' shares in a cell's neighbourhood, estimated from its observed neighbours'
//! own probabilities as a prior shift (Saerens, Latinne & Decaestecker, "Adjusting the
//! outputs of a classifier to new a priori probabilities", Neural Computation 14, 2002).
//!
//! Each neighbour's probabilities p_j assume the training data's condition shares b (equal:
//! the data cycles through its conditions). If the neighbourhood's shares are π instead, a
//! neighbour's posterior is q_j ∝ p_j π / b, and π is the mean of the q_j: expectation
//! maximisation of the neighbours' likelihood in π, started from the mean of the p_j (its
//! first step) and run until it settles. The mean alone is the shares blurred by every
//! neighbour's doubt; the fixed point undoes that: a neighbourhood whose cells lean wet at
//! 0.6 each is mostly wet, not 60 % wet. The cell itself is left out, so its own evidence is
//! not counted twice, and the neighbours' published (neighbour-informed) conditions never
//! enter, so nothing echoes. The maximisation step takes a Dirichlet(2) prior on π with the
//! neighbours counted as at most a stated number of independent views: the fixed point
//! takes their errors as independent, and one surface's cells share theirs.
//! `docs/perception.md` ("Neighbours as a prior shift") measures it: off by default.

use terraspec_ipc::MAX_CONDITIONS;

/// Iterations at most per estimate. A cell's estimate starts from its last (each time it is
/// judged), so its shares settle over its cycles; three cost the condition stage about
/// 0.5 ms a cycle more at 2,500 cells on Zen 2 (twelve: 1.9 ms).
const MAX_ITERATIONS: usize = 3;
/// The iteration stops once no share moves by more than this.
const SETTLED: f32 = 1e-4;

/// The neighbourhood of one cell on a grid of counted cells.
#[derive(Debug, Clone, Copy)]
pub struct Neighbours<'a> {
    /// Per grid cell (row-major, `width` wide), `conditions` probabilities and then a 1 when
    /// the cell counts (0 and zeros otherwise).
    pub grid: &'a [f32],
    /// Grid width.
    pub width: usize,
    /// Grid height.
    pub height: usize,
    /// Values per grid cell (`conditions` + 1).
    pub stride: usize,
    /// The cell's place in the grid.
    pub at: usize,
    /// Neighbours within this many cells along x and y count.
    pub radius: usize,
}

/// The shares π over `conditions` conditions in `neighbours`, each at least `min_share`
/// (then renormalised), started from `start` (the mean of the neighbours' probabilities, or
/// the cell's last shares); `start`, floored and normalised, when no neighbour counts. The
/// neighbours count as at most `views` independent views (a surface's cells share their
/// error), with a Dirichlet(2) prior: with `views` V, no share is below 1 / (V + M) of M
/// conditions.
pub fn shares(
    neighbours: &Neighbours,
    conditions: usize,
    start: &[f32; MAX_CONDITIONS],
    min_share: f32,
    views: f32,
) -> [f32; MAX_CONDITIONS] {
    let n = conditions;
    let mut pi = *start;
    floor_and_normalise(&mut pi[..n], min_share);
    let Neighbours { grid, width, height, stride, at, radius } = *neighbours;
    let (cx, cy) = (at % width, at / width);
    let (x0, x1) = (cx.saturating_sub(radius), (cx + radius).min(width - 1));
    let (y0, y1) = (cy.saturating_sub(radius), (cy + radius).min(height - 1));
    for _ in 0..MAX_ITERATIONS {
        // π / b, with b equal: π alone (the normalisation below removes the constant).
        let mut acc = [0.0f32; MAX_CONDITIONS];
        let mut count = 0.0f32;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let i = y * width + x;
                let g = &grid[i * stride..(i + 1) * stride];
                if i == at || g[n] == 0.0 {
                    continue;
                }
                let mut q = [0.0f32; MAX_CONDITIONS];
                let mut sum = 0.0;
                for c in 0..n {
                    q[c] = g[c] * pi[c];
                    sum += q[c];
                }
                if sum > 0.0 {
                    let inv = 1.0 / sum;
                    acc.iter_mut().zip(&q).take(n).for_each(|(a, q)| *a += q * inv);
                    count += 1.0;
                }
            }
        }
        if count == 0.0 {
            return pi;
        }
        // The maximum a posteriori shares under a Dirichlet(2) prior, the neighbours counted
        // as at most `views` independent views.
        let w = count.min(views);
        let mut next = [0.0f32; MAX_CONDITIONS];
        next.iter_mut().zip(&acc).take(n).for_each(|(p, a)| *p = (w * a / count + 1.0) / (w + n as f32));
        floor_and_normalise(&mut next[..n], min_share);
        let moved = (0..n).map(|c| (next[c] - pi[c]).abs()).fold(0.0, f32::max);
        pi = next;
        if moved < SETTLED {
            break;
        }
    }
    pi
}

/// Raises every value of `p` to at least `floor` and scales them to sum to 1 (equal
/// shares when they sum to nothing).
fn floor_and_normalise(p: &mut [f32], floor: f32) {
    p.iter_mut().for_each(|v| *v = v.max(floor));
    let sum: f32 = p.iter().sum();
    if sum > 0.0 && sum.is_finite() {
        p.iter_mut().for_each(|v| *v /= sum);
    } else {
        let equal = 1.0 / p.len() as f32;
        p.iter_mut().for_each(|v| *v = equal);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `w` × `h` grid of 3 conditions where `probs(x, y)` gives each counted cell's
    /// probabilities (`None`: not counted).
    fn grid(w: usize, h: usize, probs: impl Fn(usize, usize) -> Option<[f32; 3]>) -> Vec<f32> {
        let mut g = vec![0.0; w * h * 4];
        for y in 0..h {
            for x in 0..w {
                if let Some(p) = probs(x, y) {
                    g[(y * w + x) * 4..(y * w + x) * 4 + 3].copy_from_slice(&p);
                    g[(y * w + x) * 4 + 3] = 1.0;
                }
            }
        }
        g
    }

    /// The shares after `calls` estimates, each started from the last (as a cell's are).
    fn settled(n: &Neighbours, start: [f32; MAX_CONDITIONS], views: f32, calls: usize) -> [f32; MAX_CONDITIONS] {
        (0..calls).fold(start, |pi, _| shares(n, 3, &pi, 0.02, views))
    }

    fn mean_start(g: &[f32]) -> [f32; MAX_CONDITIONS] {
        let mut s = [0.0; MAX_CONDITIONS];
        for cell in g.chunks(4).filter(|c| c[3] > 0.0) {
            (0..3).for_each(|c| s[c] += cell[c]);
        }
        s
    }

    #[test]
    fn a_neighbourhood_of_doubtful_wet_cells_is_mostly_wet() {
        // A head that says wet 0.6 on wet ground and dry 0.6 on dry ground, calibrated: a
        // region three quarters wet.
        let g = grid(9, 9, |x, y| Some(if (x + 9 * y) % 4 == 0 { [0.6, 0.3, 0.1] } else { [0.3, 0.6, 0.1] }));
        let n = Neighbours { grid: &g, width: 9, height: 9, stride: 4, at: 40, radius: 4 };
        let pi = settled(&n, mean_start(&g), f32::INFINITY, 10);
        let mean_wet = 0.75 * 0.6 + 0.25 * 0.3;
        assert!(pi[1] > mean_wet + 0.15, "shares {pi:?} against the mean's wet {mean_wet}");
        assert!(pi[2] < 0.05, "no cell leans icy: {pi:?}");
        assert_eq!(pi[3], 0.0, "a fourth condition the model lacks");
        assert!((pi[..3].iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn the_cell_itself_and_cells_not_counted_are_left_out_and_views_cap_the_count() {
        // Every neighbour is sure of dry; the centre (sure of wet) and the uncounted cells
        // must not move that.
        let g = grid(5, 5, |x, y| match (x, y) {
            (2, 2) => Some([0.0, 1.0, 0.0]),
            (0, _) => None,
            _ => Some([0.98, 0.01, 0.01]),
        });
        let n = Neighbours { grid: &g, width: 5, height: 5, stride: 4, at: 12, radius: 2 };
        let pi = settled(&n, [1.0 / 3.0; MAX_CONDITIONS], f32::INFINITY, 10);
        assert!(pi[0] > 0.9, "{pi:?}");
        // 19 counted neighbours, sure of dry, leave every other condition 1 / (19 + 3) (a
        // Dirichlet(2) prior's most likely shares); counted as 10 independent views, 1 / 13.
        assert!((pi[1] - 1.0 / 22.0).abs() < 0.005 && (pi[2] - 1.0 / 22.0).abs() < 0.005, "{pi:?}");
        let pi = settled(&n, [1.0 / 3.0; MAX_CONDITIONS], 10.0, 10);
        assert!((pi[1] - 1.0 / 13.0).abs() < 0.005 && (pi[2] - 1.0 / 13.0).abs() < 0.005, "{pi:?}");
    }

    #[test]
    fn without_counted_neighbours_the_start_is_kept() {
        let g = grid(3, 3, |x, y| (x == 1 && y == 1).then_some([0.1, 0.8, 0.1]));
        let n = Neighbours { grid: &g, width: 3, height: 3, stride: 4, at: 4, radius: 1 };
        let start = [0.5, 0.3, 0.2, 0.0];
        assert_eq!(shares(&n, 3, &start, 0.02, f32::INFINITY), start);
    }

    #[test]
    fn warm_and_cold_starts_settle_at_the_same_shares() {
        // The likelihood is concave in the shares: one maximum, whatever the start. Near a
        // floored share expectation maximisation crawls, so it takes a cell's cycles.
        let g = grid(11, 11, |x, _| Some(if x < 6 { [0.55, 0.4, 0.05] } else { [0.35, 0.6, 0.05] }));
        let n = Neighbours { grid: &g, width: 11, height: 11, stride: 4, at: 60, radius: 5 };
        let cold = settled(&n, mean_start(&g), f32::INFINITY, 120);
        let warm = settled(&n, [0.05, 0.9, 0.05, 0.0], f32::INFINITY, 120);
        (0..3).for_each(|c| assert!((cold[c] - warm[c]).abs() < 0.02, "{cold:?} {warm:?}"));
    }
}
