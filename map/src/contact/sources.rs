//! How far each contact source (wheel, foot) can be trusted, learned from how it agrees with
//! the other sources.
//!
//! When a source's first sample lands on a cell other sources already measured, the
//! difference d between its sample and their estimate is a comparison of it against them.
//! Each source keeps:
//!
//! - a **bias**, subtracted from its samples before they are fused: an integrator that moves
//!   the arriving source by `rate · d` and the sources it was compared with by
//!   `−rate · d / n` each (so two wheels that always share a track split their disagreement,
//!   and a pair's mean is left alone: which of the two is wrong is not knowable from them),
//!   re-centred after every update so the median source has none (the consensus is the
//!   reference, not any one wheel);
//! - a **variance scale**: the running mean of its normalised squared (bias-corrected)
//!   innovation divided by the median source's, at least 1, on its reported variances.
//!   Dividing by the median, not by 1, means a map whose variances are off inflates no
//!   source for it, while one that claims a precision it does not have loses weight.
//!
//! The model's friction is not a reference here: the online correction learns from what the
//! wheels measure, so comparing wheels against it would be circular.

use terraspec_ipc::correction::{SourceHealth, MAX_CONTACT_SOURCES};

/// Comparisons a source needs before its bias and scale are applied.
const MIN_COMPARISONS: u32 = 20;
/// Largest inflation.
const MAX_SCALE: f32 = 1e3;
/// Largest bias a source may be corrected by.
const MAX_BIAS: f32 = 1.0;

/// Running statistics of one source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SourceStats {
    /// Samples fused from it.
    pub samples: u32,
    /// Comparisons it took part in, arriving or compared with.
    pub compared: u32,
    /// Running mean of its normalised squared innovations.
    pub nis_mean: f32,
    /// Its estimated bias (friction units).
    pub bias: f32,
}

impl Default for SourceStats {
    fn default() -> Self {
        SourceStats { samples: 0, compared: 0, nis_mean: 1.0, bias: 0.0 }
    }
}

/// Every source's statistics, by dense source index.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceBook {
    stats: Vec<SourceStats>,
    rate: f32,
}

impl SourceBook {
    /// Room for `sources` sources (at most [`MAX_CONTACT_SOURCES`]); `rate` is the weight of
    /// a new comparison.
    pub fn new(sources: usize, rate: f32) -> SourceBook {
        SourceBook { stats: vec![SourceStats::default(); sources.min(MAX_CONTACT_SOURCES)], rate }
    }

    /// Counts a fused sample of `source`.
    pub fn count(&mut self, source: u32) {
        if let Some(s) = self.stats.get_mut(source as usize) {
            s.samples = s.samples.saturating_add(1);
        }
    }

    /// Records a comparison: `source`'s bias-corrected sample minus the estimate of the
    /// sources in bit mask `against`, with variance `innovation_var`.
    pub fn compare(&mut self, source: u32, against: u32, innovation: f32, innovation_var: f32) {
        let against = against & !(1u32.checked_shl(source).unwrap_or(0));
        let others = against.count_ones();
        let ok = innovation.is_finite() && innovation_var.is_finite() && innovation_var > 0.0;
        if !ok || others == 0 || source as usize >= self.stats.len() {
            return;
        }
        let rate = self.rate;
        let s = &mut self.stats[source as usize];
        let nis = (innovation * innovation / innovation_var).min(MAX_SCALE);
        // The first comparisons weigh more, so the mean starts from data, not from its prior.
        let nis_rate = rate.max(1.0 / (s.compared as f32 + 1.0));
        s.nis_mean += nis_rate * (nis - s.nis_mean);
        s.compared = s.compared.saturating_add(1);
        s.bias += rate * innovation;
        for (i, other) in self.stats.iter_mut().enumerate() {
            if against & (1 << i) != 0 {
                other.bias -= rate * innovation / others as f32;
                other.compared = other.compared.saturating_add(1);
            }
        }
        self.recentre();
    }

    /// Shifts every bias so that the median source's is zero.
    fn recentre(&mut self) {
        let mut biases = [0f32; MAX_CONTACT_SOURCES];
        let mut n = 0;
        for s in self.stats.iter().filter(|s| s.samples > 0 || s.compared > 0) {
            biases[n] = s.bias;
            n += 1;
        }
        if n == 0 {
            return;
        }
        let biases = &mut biases[..n];
        biases.sort_by(f32::total_cmp);
        let median = if n % 2 == 1 { biases[n / 2] } else { 0.5 * (biases[n / 2 - 1] + biases[n / 2]) };
        for s in &mut self.stats {
            s.bias = (s.bias - median).clamp(-MAX_BIAS, MAX_BIAS);
        }
    }

    /// The bias subtracted from `source`'s samples (0 until it has been compared enough).
    pub fn bias(&self, source: u32) -> f32 {
        self.stats.get(source as usize).filter(|s| s.compared >= MIN_COMPARISONS).map_or(0.0, |s| s.bias)
    }

    /// Factor on `source`'s reported variances (≥ 1).
    pub fn variance_scale(&self, source: u32) -> f32 {
        let Some(s) = self.stats.get(source as usize) else { return 1.0 };
        if s.compared < MIN_COMPARISONS {
            return 1.0;
        }
        let mut settled = [0f32; MAX_CONTACT_SOURCES];
        let mut n = 0;
        for other in self.stats.iter().filter(|o| o.compared >= MIN_COMPARISONS) {
            settled[n] = other.nis_mean;
            n += 1;
        }
        let settled = &mut settled[..n];
        settled.sort_by(f32::total_cmp);
        let median = settled[n / 2].max(f32::MIN_POSITIVE);
        (s.nis_mean / median).clamp(1.0, MAX_SCALE)
    }

    /// The statistics of every source.
    pub fn stats(&self) -> &[SourceStats] {
        &self.stats
    }

    /// Replaces the statistics (snapshot restore); extra entries are ignored.
    pub fn restore(&mut self, stats: &[SourceStats]) {
        for (d, s) in self.stats.iter_mut().zip(stats) {
            *d = *s;
        }
    }

    /// The wire view of source `index`, whose writer calls it `id`.
    pub fn health(&self, index: usize, id: u32) -> SourceHealth {
        let s = self.stats.get(index).copied().unwrap_or_default();
        SourceHealth {
            source: id,
            samples: s.samples,
            variance_scale: self.variance_scale(index as u32),
            bias: self.bias(index as u32),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Rng;

    #[test]
    fn a_wheel_that_reads_low_is_found_among_four_that_share_cells() {
        let mut book = SourceBook::new(4, 0.02);
        let mut rng = Rng(3);
        for _ in 0..400 {
            // Each cell: three of the four wheels in a random order, each compared with the
            // mean of those before it. Wheel 3 reads 0.2 low; the others ±0.02.
            let start = (rng.uniform() * 4.0) as u32 % 4;
            let (mut sum, mut mask, mut n) = (0.0, 0u32, 0);
            for k in 0..3 {
                let s = (start + k) % 4;
                book.count(s);
                let raw = if s == 3 { -0.2 } else { 0.0 } + 0.02 * rng.normal32();
                let z = raw - book.bias(s);
                if n > 0 {
                    book.compare(s, mask, z - sum / n as f32, 4e-4 + 4e-4 / n as f32);
                }
                (sum, mask, n) = (sum + z, mask | 1 << s, n + 1);
            }
        }
        assert!((book.bias(3) + 0.2).abs() < 0.03, "the liar's bias: {}", book.bias(3));
        for s in 0..3 {
            assert!(book.bias(s).abs() < 0.03, "honest wheel {s}: {}", book.bias(s));
            assert!(book.variance_scale(s) < 1.5, "honest wheel {s}: ×{}", book.variance_scale(s));
        }
        assert_eq!(book.variance_scale(99), 1.0, "an unknown source is not inflated");
    }

    #[test]
    fn two_wheels_on_one_track_split_their_disagreement() {
        // Wheel 0 (front) reads 0.03 high and always arrives first; wheel 1 (rear) follows it.
        let mut book = SourceBook::new(2, 0.02);
        for _ in 0..500 {
            book.count(0);
            book.count(1);
            let front = 0.03 - book.bias(0);
            let rear = -book.bias(1);
            book.compare(1, 1, rear - front, 8e-4);
        }
        let (b0, b1) = (book.bias(0), book.bias(1));
        assert!((b0 - b1 - 0.03).abs() < 0.005, "the pair's difference is removed: {b0} {b1}");
        assert!((b0 + b1).abs() < 0.005, "…and their mean, which they cannot know, left alone: {b0} {b1}");
    }

    #[test]
    fn a_source_claiming_too_much_precision_is_inflated() {
        let mut book = SourceBook::new(3, 0.02);
        let mut rng = Rng(9);
        for _ in 0..300 {
            for s in 0..3u32 {
                book.count(s);
                // Source 2's errors are 5x what it (and the others) report.
                let sigma = if s == 2 { 0.1 } else { 0.02 };
                book.compare(s, 0b111, sigma * rng.normal32(), 8e-4);
            }
        }
        assert!(book.variance_scale(2) > 8.0, "×{}", book.variance_scale(2));
        assert!(book.variance_scale(0) < 1.5 && book.variance_scale(1) < 1.5);
    }
}
