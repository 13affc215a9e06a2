//! sRGB pixels in linear light: the decoding and the luminance weights the daemon's
//! brightness context and the synthetic camera share.

/// Rec. 709 luminance weights of linear R, G and B.
pub const REC709_LUMA: [f64; 3] = [0.2126, 0.7152, 0.0722];

/// An 8-bit sRGB value in linear light, 0 to 1.
pub fn srgb_to_linear(c: u8) -> f64 {
    let c = f64::from(c) / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// [`srgb_to_linear`] of every 8-bit value, as a table.
pub fn srgb_table() -> &'static [f32; 256] {
    static TABLE: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|i| srgb_to_linear(i as u8) as f32))
}

/// Mean luminance of row-major sRGB8 pixels `rgb`, in linear light (0 for none).
pub fn mean_luminance(rgb: &[u8]) -> f64 {
    let sum: f64 = rgb
        .chunks_exact(3)
        .map(|px| px.iter().zip(REC709_LUMA).map(|(&c, w)| w * srgb_to_linear(c)).sum::<f64>())
        .sum();
    sum / (rgb.len() / 3).max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_decodes_to_linear_light_and_grey_keeps_its_luminance() {
        assert_eq!(srgb_to_linear(0), 0.0);
        assert_eq!(srgb_to_linear(255), 1.0);
        // sRGB 118 is about 18 % grey; the linear segment ends at 10/255.
        assert!((srgb_to_linear(118) - 0.181).abs() < 1e-3);
        assert!((srgb_to_linear(10) - 10.0 / 255.0 / 12.92).abs() < 1e-12);
        assert!((f64::from(srgb_table()[118]) - srgb_to_linear(118)).abs() < 1e-7);
        assert!((mean_luminance(&[118; 12]) - srgb_to_linear(118)).abs() < 1e-12);
        assert_eq!(mean_luminance(&[]), 0.0);
    }
}
