//! Probability vectors: the one softmax and argmax the model's decoder, the map's cells and
//! the provider check share.

/// Index and value of the largest entry (the first of equals); `(0, f32::MIN)` when empty.
/// NaN entries never win.
pub fn argmax(probs: &[f32]) -> (usize, f32) {
    probs.iter().copied().enumerate().fold((0, f32::MIN), |best, (i, p)| if p > best.1 { (i, p) } else { best })
}

/// Softmax of `logits` into `out` (the shorter of the two sets the length), shifted by the
/// largest logit so that large logits do not overflow.
pub fn softmax_into(logits: &[f32], out: &mut [f32]) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for (o, &l) in out.iter_mut().zip(logits) {
        *o = (l - max).exp();
        sum += *o;
    }
    out.iter_mut().for_each(|o| *o /= sum);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_takes_the_first_of_equals_and_skips_nan() {
        assert_eq!(argmax(&[0.2, 0.5, 0.5, 0.1]), (1, 0.5));
        assert_eq!(argmax(&[f32::NAN, 0.3, 0.1]), (1, 0.3));
        assert_eq!(argmax(&[]), (0, f32::MIN));
    }

    #[test]
    fn softmax_sums_to_one_and_survives_large_logits() {
        let mut out = [0.0; 3];
        softmax_into(&[1000.0, 1000.0, -1000.0], &mut out);
        assert!((out[0] - 0.5).abs() < 1e-6 && (out[1] - 0.5).abs() < 1e-6 && out[2] == 0.0, "{out:?}");
        softmax_into(&[0.0, (2.0f32).ln(), 0.0], &mut out);
        assert!((out.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((out[1] - 0.5).abs() < 1e-6, "{out:?}");
    }
}
