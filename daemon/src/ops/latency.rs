//! Latency percentiles over a sliding window of recent samples, without allocating after
//! construction.

/// Samples kept per stage: at 10 frames a second, the last ~100 s.
const WINDOW: usize = 1024;

/// Recent durations of one stage (µs).
#[derive(Debug, Clone)]
pub struct LatencyWindow {
    samples: Vec<f32>,
    scratch: Vec<f32>,
    next: usize,
    filled: usize,
    max: f32,
}

impl Default for LatencyWindow {
    fn default() -> Self {
        LatencyWindow { samples: vec![0.0; WINDOW], scratch: vec![0.0; WINDOW], next: 0, filled: 0, max: 0.0 }
    }
}

impl LatencyWindow {
    /// Records one duration (µs).
    pub fn record(&mut self, micros: f32) {
        self.samples[self.next] = micros;
        self.next = (self.next + 1) % WINDOW;
        self.filled = (self.filled + 1).min(WINDOW);
        self.max = self.max.max(micros);
    }

    /// (p50, p99, max, samples) over the window; zeros when empty.
    pub fn summary(&mut self) -> (f32, f32, f32, u32) {
        if self.filled == 0 {
            return (0.0, 0.0, 0.0, 0);
        }
        let n = self.filled;
        self.scratch[..n].copy_from_slice(&self.samples[..n]);
        let values = &mut self.scratch[..n];
        (percentile(values, 0.5), percentile(values, 0.99), self.max, n as u32)
    }
}

/// The `q` quantile of `values` (nearest rank), reordering them in place.
pub fn percentile(values: &mut [f32], q: f64) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let rank = ((values.len() as f64 * q).ceil() as usize).clamp(1, values.len()) - 1;
    *values.select_nth_unstable_by(rank, f32::total_cmp).1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_window() {
        let mut w = LatencyWindow::default();
        for v in 1..=100 {
            w.record(v as f32);
        }
        assert_eq!(w.summary(), (50.0, 99.0, 100.0, 100));
    }

    #[test]
    fn window_forgets_old_samples_but_not_the_max() {
        let mut w = LatencyWindow::default();
        w.record(1e6);
        for _ in 0..WINDOW {
            w.record(5.0);
        }
        assert_eq!(w.summary(), (5.0, 5.0, 1e6, WINDOW as u32));
    }
}
