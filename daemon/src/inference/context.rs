//! The model's per-patch `context` input (contract v2, `docs/model-contract.md`): what the
//! camera reports about a frame's exposure, so brightness is observable to the model.
//!
//! Every field is defined once here, as the training side defines it
//! (`training/terraspec_train/context.py`): a model lists the fields it was trained with in
//! `terraspec.context_fields`, and the daemon fills them, in that order, for every patch of
//! the frame. A name this daemon does not know fails the model at load.

use terraspec_core::colour::{srgb_table, REC709_LUMA};
use terraspec_core::metadata_keys as keys;
use terraspec_ipc::frame::{meta_flags, CameraMetadata, FrameGeometry};

use crate::inference::contract::MetadataError;

/// One context column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContextField {
    /// log2(exposure_s · analog_gain · digital_gain / R), R the model's reference exposure.
    Log2ExposureRel,
    /// log2(wb_r / wb_g).
    Log2WbR,
    /// log2(wb_b / wb_g).
    Log2WbB,
    /// 1 when the frame carried exposure metadata, else 0.
    MetadataValid,
    /// log2 of the mean linear luma over the lower half of the frame, floored at 1/1024.
    FrameLog2Luma,
}

impl ContextField {
    /// Every field, with its name in `terraspec.context_fields`.
    pub const ALL: [(ContextField, &'static str); 5] = [
        (ContextField::Log2ExposureRel, "log2_exposure_rel"),
        (ContextField::Log2WbR, "log2_wb_r"),
        (ContextField::Log2WbB, "log2_wb_b"),
        (ContextField::MetadataValid, "metadata_valid"),
        (ContextField::FrameLog2Luma, "frame_log2_luma"),
    ];

    /// The field named `name`, `None` for a name this daemon does not know.
    pub fn from_name(name: &str) -> Option<ContextField> {
        Self::ALL.iter().find(|(_, n)| *n == name).map(|(f, _)| *f)
    }
}

/// Floor of the mean luma before its log (1/1024: a black frame stays finite).
const LUMA_FLOOR: f64 = 1.0 / 1024.0;

/// The context a model asks for: its fields in column order and its reference exposure.
#[derive(Debug, Clone, PartialEq)]
pub struct ContextSpec {
    /// Columns, in the model's order.
    pub fields: Vec<ContextField>,
    /// R of `log2_exposure_rel` (seconds × gain).
    pub reference_exposure: f64,
}

impl ContextSpec {
    /// Reads the field names; an unknown one is named in the error.
    pub fn parse(names: &[String], reference_exposure: f64) -> Result<ContextSpec, MetadataError> {
        let fields = names
            .iter()
            .map(|n| {
                ContextField::from_name(n).ok_or_else(|| {
                    let known: Vec<&str> = ContextField::ALL.iter().map(|(_, n)| *n).collect();
                    let rule = format!("names `{n}`, which this daemon cannot fill (known: {known:?})");
                    MetadataError::Invalid { key: keys::CONTEXT_FIELDS, rule }
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        if !(reference_exposure.is_finite() && reference_exposure > 0.0) {
            let rule = format!("must be a positive number, not {reference_exposure}");
            return Err(MetadataError::Invalid { key: keys::CONTEXT_REFERENCE_EXPOSURE, rule });
        }
        Ok(ContextSpec { fields, reference_exposure })
    }

    /// Columns per patch.
    pub fn width(&self) -> usize {
        self.fields.len()
    }

    /// Fills `out` (one row, [`Self::width`] values) for a frame with metadata `meta` and
    /// pixels `pixels` of geometry `geometry`. Without exposure metadata every
    /// metadata-derived column and the flag are 0.
    pub fn fill(&self, meta: &CameraMetadata, pixels: &[u8], geometry: &FrameGeometry, out: &mut [f32]) {
        let product = meta.exposure_product();
        let exposed = product.is_some();
        let wb = |g: f32| if exposed && meta.valid & meta_flags::WHITE_BALANCE != 0 { f64::from(g) } else { 1.0 };
        for (field, slot) in self.fields.iter().zip(out.iter_mut()) {
            let value = match field {
                ContextField::Log2ExposureRel => product.map_or(0.0, |p| (p / self.reference_exposure).log2()),
                ContextField::MetadataValid => f64::from(u8::from(exposed)),
                ContextField::Log2WbR => (wb(meta.wb_gains[0]) / wb(meta.wb_gains[1])).log2(),
                ContextField::Log2WbB => (wb(meta.wb_gains[2]) / wb(meta.wb_gains[1])).log2(),
                ContextField::FrameLog2Luma => lower_half_log2_luma(pixels, geometry),
            };
            *slot = value as f32;
        }
    }
}

/// log2 of the mean linear (sRGB-decoded) luma over the lower half of the frame.
fn lower_half_log2_luma(pixels: &[u8], g: &FrameGeometry) -> f64 {
    let decode = srgb_table();
    let [r, gr, b] = g.format.rgb_offsets();
    let bpp = g.format.bytes_per_pixel();
    let (mut sum, mut n) = (0.0f64, 0usize);
    for row in g.height / 2..g.height {
        let line = &pixels[row * g.stride..row * g.stride + g.width * bpp];
        for px in line.chunks_exact(bpp) {
            sum += f64::from(
                REC709_LUMA[0] as f32 * decode[px[r] as usize]
                    + REC709_LUMA[1] as f32 * decode[px[gr] as usize]
                    + REC709_LUMA[2] as f32 * decode[px[b] as usize],
            );
            n += 1;
        }
    }
    (sum / n.max(1) as f64).max(LUMA_FLOOR).log2()
}

#[cfg(test)]
mod tests {
    use terraspec_ipc::frame::PixelFormat;

    use super::*;

    fn spec(names: &[&str]) -> ContextSpec {
        ContextSpec::parse(&names.iter().map(|s| s.to_string()).collect::<Vec<_>>(), 0.003).unwrap()
    }

    const GRAY: FrameGeometry = FrameGeometry { width: 4, height: 4, stride: 12, format: PixelFormat::Rgb8 };

    #[test]
    fn a_frame_with_known_metadata_gives_the_documented_vector() {
        // docs/model-contract.md's example: 1/500 s, gains 2 and 1.5, WB (2.0, 1.0, 1.6).
        let meta = CameraMetadata {
            valid: meta_flags::ALL,
            exposure_s: 0.002,
            analog_gain: 2.0,
            digital_gain: 1.5,
            wb_gains: [2.0, 1.0, 1.6],
            reserved: 0,
        };
        let s = spec(&["log2_exposure_rel", "log2_wb_r", "log2_wb_b", "metadata_valid"]);
        let mut out = [9.0f32; 4];
        s.fill(&meta, &[128; 48], &GRAY, &mut out);
        let want = [1.0, 1.0, 0.678_072, 1.0];
        assert!(out.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-5), "{out:?}");
        // Gains the camera does not report count as 1.
        let exposure_only = CameraMetadata { valid: meta_flags::EXPOSURE, ..meta };
        s.fill(&exposure_only, &[128; 48], &GRAY, &mut out);
        assert!((out[0] - (0.002f32 / 0.003).log2()).abs() < 1e-5 && out[1] == 0.0 && out[3] == 1.0, "{out:?}");
    }

    #[test]
    fn without_metadata_every_metadata_column_is_zero_and_luma_still_counts() {
        let s = spec(&["metadata_valid", "log2_exposure_rel", "log2_wb_r", "frame_log2_luma"]);
        let mut out = [9.0f32; 4];
        let wb_only =
            CameraMetadata { valid: meta_flags::WHITE_BALANCE, wb_gains: [2.0, 1.0, 1.0], ..CameraMetadata::NONE };
        for meta in [CameraMetadata::NONE, wb_only] {
            s.fill(&meta, &[128; 48], &GRAY, &mut out);
            assert_eq!(&out[..3], &[0.0; 3]);
            // Mid-grey 128 decodes to 0.2158: log2 = -2.212.
            assert!((out[3] - (-2.2122)).abs() < 1e-3, "{out:?}");
        }
        // Only the lower half counts: black above, white below.
        let mut half = [0u8; 48];
        half[24..].fill(255);
        s.fill(&CameraMetadata::NONE, &half, &GRAY, &mut out);
        assert!(out[3].abs() < 1e-4, "{out:?}");
    }

    #[test]
    fn an_unknown_field_or_a_bad_reference_is_named() {
        let err = ContextSpec::parse(&["sun_elevation".into()], 0.003).unwrap_err().to_string();
        assert!(err.contains("terraspec.context_fields`: names `sun_elevation`"), "{err}");
        let err = ContextSpec::parse(&["metadata_valid".into()], 0.0).unwrap_err().to_string();
        assert!(err.contains("context_reference_exposure"), "{err}");
    }
}
