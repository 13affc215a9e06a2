//! A frame's half-resolution level, for the cells that cover many more pixels than a patch.
//!
//! A near cell spans 100–150 frame pixels across; warped straight from the frame, each of
//! its 48 × 48 patch pixels averages up to 3 × 3 bilinear samples. From the 2 × 2
//! box-filtered half-resolution level the same cell needs 1 (at most 2 × 2), so the level
//! is built per frame (in RGB8, whatever the frame's layout), band by band as the cells
//! that need it reach into each band (near cells fill only the lower part of a frame), and
//! every such cell is warped from it. Level pixel (i, j) averages frame pixels
//! 2i..2i+1 × 2j..2j+1, so its centre is at frame (2i + 0.5, 2j + 0.5).

use terraspec_ipc::frame::{FrameGeometry, PixelFormat};

use crate::patches::patch::warp_patch;

/// A cell this many times wider than the patch (in frame pixels) is warped from the
/// half-resolution level: below it the frame itself needs at most 2 × 2 samples a pixel.
const USE_HALF_ABOVE: f64 = 1.0;

/// Level rows built at a time.
const BAND_ROWS: usize = 8;

/// The half-resolution level of the current frame, rebuilt when the frame changes.
#[derive(Debug, Default)]
pub struct HalfScale {
    rgb: Vec<u8>,
    /// Which bands of [`BAND_ROWS`] level rows hold the current frame.
    built: Vec<bool>,
    /// Scratch: the column sums of one pair of frame rows.
    column_sums: Vec<u16>,
    geometry: Option<FrameGeometry>,
    frame: Option<(u64, u64)>,
}

impl HalfScale {
    /// Warps `quad` of frame `key` (its sequence and stamp) into `out`, from the
    /// half-resolution level when the cell is large enough to profit, else from the frame.
    pub fn warp(
        &mut self,
        key: (u64, u64),
        frame: &[u8],
        g: &FrameGeometry,
        quad: &[[f64; 2]; 4],
        hw: [usize; 2],
        out: &mut [u8],
    ) {
        let side = crate::patches::projection::quad_area(quad).sqrt();
        if side <= USE_HALF_ABOVE * hw[1] as f64 || g.width < 2 || g.height < 2 {
            return warp_patch(frame, g, quad, hw, out);
        }
        if self.frame != Some(key) {
            self.start(g);
            self.frame = Some(key);
        }
        let half = self.geometry.expect("started just above");
        let scaled = quad.map(|[x, y]| [(x - 0.5) * 0.5, (y - 0.5) * 0.5]);
        // A ground cell's quad is convex (every corner is in front of the camera), so its
        // samples and their lower bilinear taps lie within its corners' rows, plus one.
        let (top, bottom) =
            scaled.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(t, b), p| (t.min(p[1]), b.max(p[1])));
        let last = half.height - 1;
        let rows = (top.floor().clamp(0.0, last as f64) as usize)
            ..=(bottom.floor().clamp(0.0, last as f64) as usize + 1).min(last);
        self.build_rows(frame, g, rows);
        warp_patch(&self.rgb, &half, &scaled, hw, out);
    }

    /// Starts the level of a new frame: nothing built yet.
    fn start(&mut self, g: &FrameGeometry) {
        let (w, h) = (g.width / 2, g.height / 2);
        self.rgb.resize(w * h * 3, 0);
        self.built.clear();
        self.built.resize(h.div_ceil(BAND_ROWS), false);
        self.geometry = Some(FrameGeometry { width: w, height: h, stride: w * 3, format: PixelFormat::Rgb8 });
    }

    /// Builds the bands of the level holding `rows` that are not built yet, from a
    /// validated frame.
    fn build_rows(&mut self, frame: &[u8], g: &FrameGeometry, rows: std::ops::RangeInclusive<usize>) {
        let (w, h) = (g.width / 2, g.height / 2);
        let offsets = g.format.rgb_offsets();
        for band in rows.start() / BAND_ROWS..=rows.end() / BAND_ROWS {
            if std::mem::replace(&mut self.built[band], true) {
                continue;
            }
            let band_rows = band * BAND_ROWS..((band + 1) * BAND_ROWS).min(h);
            let (sums, rgb) = (&mut self.column_sums, &mut self.rgb);
            match g.format.bytes_per_pixel() {
                3 => downsample::<3>(frame, g.stride, w, band_rows, offsets, sums, rgb),
                _ => downsample::<4>(frame, g.stride, w, band_rows, offsets, sums, rgb),
            }
        }
    }

    /// Builds the whole level of a new frame.
    #[cfg(test)]
    fn build(&mut self, frame: &[u8], g: &FrameGeometry) {
        self.start(g);
        self.build_rows(frame, g, 0..=g.height / 2 - 1);
    }
}

/// 2 × 2 box filter of a `BPP`-byte layout into `rows` of tight RGB8 rows of `w` pixels:
/// each pair of frame rows is summed into `column_sums` (one vector pass), then
/// neighbouring pixels of the sums are added and rounded.
fn downsample<const BPP: usize>(
    frame: &[u8],
    stride: usize,
    w: usize,
    rows: std::ops::Range<usize>,
    [r, g, b]: [usize; 3],
    column_sums: &mut Vec<u16>,
    out: &mut [u8],
) {
    column_sums.resize(2 * w * BPP, 0);
    for (y, row) in out.chunks_exact_mut(w * 3).enumerate().skip(rows.start).take(rows.len()) {
        let upper = &frame[2 * y * stride..][..2 * w * BPP];
        let lower = &frame[(2 * y + 1) * stride..][..2 * w * BPP];
        for ((s, a), c) in column_sums.iter_mut().zip(upper).zip(lower) {
            *s = u16::from(*a) + u16::from(*c);
        }
        for (px, sums) in row.chunks_exact_mut(3).zip(column_sums.chunks_exact(2 * BPP)) {
            for (o, channel) in px.iter_mut().zip([r, g, b]) {
                *o = ((sums[channel] + sums[BPP + channel] + 2) >> 2) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(width: usize, height: usize, format: PixelFormat) -> (Vec<u8>, FrameGeometry) {
        let bpp = format.bytes_per_pixel();
        let stride = width * bpp + 4;
        let mut bytes = vec![0u8; stride * height];
        // A smooth gradient plus a fine checker, so a wrong level or offset shows.
        for y in 0..height {
            for x in 0..width {
                let o = y * stride + x * bpp;
                let fine = if (x / 3 + y / 3) % 2 == 0 { 30 } else { 0 };
                let rgb = [(x * 255 / width) as u8, (y * 255 / height) as u8, 100 + fine];
                for (k, off) in format.rgb_offsets().into_iter().enumerate() {
                    bytes[o + off] = rgb[k];
                }
            }
        }
        (bytes, FrameGeometry { width, height, stride, format })
    }

    #[test]
    fn the_level_averages_each_two_by_two_block() {
        let (bytes, g) = frame(9, 5, PixelFormat::Bgra8);
        let mut half = HalfScale::default();
        half.build(&bytes, &g);
        let level = half.geometry.unwrap();
        assert_eq!((level.width, level.height), (4, 2));
        let at = |x: usize, y: usize, c: usize| {
            let o = y * g.stride + x * 4 + g.format.rgb_offsets()[c];
            u16::from(bytes[o])
        };
        for (j, i, c) in [(0, 0, 0), (1, 3, 1), (1, 2, 2)] {
            let sum =
                at(2 * i, 2 * j, c) + at(2 * i + 1, 2 * j, c) + at(2 * i, 2 * j + 1, c) + at(2 * i + 1, 2 * j + 1, c);
            assert_eq!(u16::from(half.rgb[(j * 4 + i) * 3 + c]), (sum + 2) / 4);
        }
    }

    #[test]
    fn large_cells_from_the_level_match_the_supersampled_warp() {
        let (bytes, g) = frame(640, 480, PixelFormat::Rgb8);
        let mut half = HalfScale::default();
        // A near cell 130 px across and a far one 30 px across.
        for quad in [
            [[200.0, 300.0], [330.0, 305.0], [335.0, 420.0], [195.0, 430.0]],
            [[400.0, 100.0], [430.0, 101.0], [431.0, 126.0], [399.0, 127.0]],
        ] {
            let (mut direct, mut levelled) = (vec![0u8; 48 * 48 * 3], vec![0u8; 48 * 48 * 3]);
            warp_patch(&bytes, &g, &quad, [48, 48], &mut direct);
            half.warp((1, 1), &bytes, &g, &quad, [48, 48], &mut levelled);
            let mean_abs =
                direct.iter().zip(&levelled).map(|(a, b)| f64::from(a.abs_diff(*b))).sum::<f64>() / direct.len() as f64;
            assert!(mean_abs < 4.0, "level and frame differ by {mean_abs} levels on average for {quad:?}");
        }
    }

    #[test]
    fn cells_warped_from_bands_built_on_demand_match_the_whole_level() {
        let (bytes, g) = frame(640, 480, PixelFormat::Rgb8);
        let stale: Vec<u8> = bytes.iter().map(|v| 255 - v).collect();
        // The lazy level first holds another frame everywhere, so a band it failed to
        // rebuild would show.
        let mut lazy = HalfScale::default();
        lazy.build(&stale, &g);
        lazy.frame = Some((1, 1));
        let mut whole = HalfScale::default();
        whole.build(&bytes, &g);
        whole.frame = Some((2, 2));
        for quad in [
            [[200.0, 300.0], [330.0, 305.0], [335.0, 420.0], [195.0, 430.0]],
            [[10.0, 350.0], [150.0, 330.0], [170.0, 470.0], [5.0, 479.0]],
            [[500.0, 400.0], [640.0, 410.0], [650.0, 500.0], [490.0, 495.0]],
            [[300.0, 95.0], [420.0, 60.0], [450.0, 170.0], [320.0, 200.0]],
        ] {
            let (mut a, mut b) = (vec![0u8; 48 * 48 * 3], vec![0u8; 48 * 48 * 3]);
            lazy.warp((2, 2), &bytes, &g, &quad, [48, 48], &mut a);
            whole.warp((2, 2), &bytes, &g, &quad, [48, 48], &mut b);
            assert_eq!(a, b, "{quad:?}: the on-demand bands differ from the whole level");
        }
        assert!(lazy.built.iter().any(|b| !b), "every band was built, so none was skipped");
    }

    #[test]
    fn the_level_is_rebuilt_for_a_new_frame_only() {
        let (a, g) = frame(64, 64, PixelFormat::Rgb8);
        let b: Vec<u8> = a.iter().map(|v| 255 - v).collect();
        let quad = [[2.0, 2.0], [60.0, 2.0], [60.0, 60.0], [2.0, 60.0]];
        let mut half = HalfScale::default();
        let patch = |half: &mut HalfScale, key, bytes: &[u8]| {
            let mut out = vec![0u8; 48 * 48 * 3];
            half.warp(key, bytes, &g, &quad, [48, 48], &mut out);
            out
        };
        let first = patch(&mut half, (1, 10), &a);
        let second = patch(&mut half, (2, 20), &b);
        let inverted = first.iter().zip(&second).all(|(x, y)| (i32::from(*x) + i32::from(*y) - 255).abs() <= 1);
        assert!(inverted, "a new frame did not rebuild the level");
        // The same frame key again reuses the level built for it, whatever bytes are passed.
        assert_eq!(patch(&mut half, (2, 20), &a), second);
    }
}
