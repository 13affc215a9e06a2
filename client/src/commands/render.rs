//! `terraspec render`: one map layer as a PNG, with axes in metres, a legend or colour bar,
//! unobserved cells in grey and the robot marked with its heading.

use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::Once;

use anyhow::{anyhow, bail, Context, Result};
use image::RgbImage;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use terraspec_ipc::map::{provenance, NO_CLASS};

use crate::cli::{GlobalArgs, RenderArgs};
use crate::palette::{self, Rgb};
use terraspec_eval::MapCopy;

/// Pixels for the caption and top margin.
const TOP: u32 = 45;
/// Pixels for the x axis labels and description.
const BOTTOM: u32 = 55;
/// Pixels for the y axis labels and description.
const LEFT: u32 = 75;
/// Pixels right of the plot, before the legend.
const RIGHT: u32 = 20;
/// Width of the legend panel: room for a 24-character class name at 15 px.
pub const LEGEND_WIDTH: u32 = 210;
/// Smallest plot height, so a small map still has room for its legend.
const MIN_PLOT: u32 = 300;
/// Largest image edge: a 160-cell map at 64 px a cell would be a 40 MB bitmap.
const MAX_EDGE: u32 = 6000;
/// Pixels per axis tick label: room for "-123.5" at 13 px without overlap.
const TICK_SPACING: u32 = 70;
/// Font family registered with plotters (the embedded DejaVu Sans).
pub const FONT: &str = "sans-serif";

/// A map layer that `render` can draw.
#[derive(Debug, Clone, PartialEq)]
pub enum Layer {
    /// Argmax class, coloured by the class palette.
    Class,
    /// Fused friction coefficient, 0..1.
    Friction,
    /// Probability of the argmax class, 0..1.
    Confidence,
    /// Distance to the nearest prototype.
    Novelty,
    /// Seconds since the last observation.
    Age,
    /// Total class evidence (quality-weighted, forgotten observation count).
    Evidence,
    /// Where friction comes from: measured by wheel contacts, learned by appearance or
    /// corrected from contacts elsewhere, or the model's own.
    Measured,
    /// Whose evidence a cell holds: this robot's own, other robots' (provenance `REMOTE`,
    /// from the fleet), or both.
    Source,
    /// Probability of the named surface condition (e.g. `condition:wet`), 0..1.
    Condition(String),
    /// Fused reflectance of the band nearest to this wavelength (nm).
    Band(f32),
}

impl FromStr for Layer {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "class" => Ok(Layer::Class),
            "friction" => Ok(Layer::Friction),
            "confidence" => Ok(Layer::Confidence),
            "novelty" => Ok(Layer::Novelty),
            "age" => Ok(Layer::Age),
            "evidence" => Ok(Layer::Evidence),
            "measured" => Ok(Layer::Measured),
            "source" => Ok(Layer::Source),
            other if other.starts_with("condition:") && other.len() > "condition:".len() => {
                Ok(Layer::Condition(other["condition:".len()..].to_string()))
            }
            other => match other.strip_prefix("band:").map(|nm| nm.trim_end_matches("nm").parse::<f32>()) {
                Some(Ok(nm)) if nm.is_finite() && nm > 0.0 => Ok(Layer::Band(nm)),
                _ => Err(format!(
                    "unknown layer '{other}': use class, friction, confidence, novelty, age, evidence, \
                     measured, source, condition:NAME (e.g. condition:wet) or band:NM (e.g. band:550)"
                )),
            },
        }
    }
}

impl fmt::Display for Layer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Layer::Class => f.write_str("class"),
            Layer::Friction => f.write_str("friction"),
            Layer::Confidence => f.write_str("confidence"),
            Layer::Novelty => f.write_str("novelty"),
            Layer::Age => f.write_str("age"),
            Layer::Evidence => f.write_str("evidence"),
            Layer::Measured => f.write_str("measured"),
            Layer::Source => f.write_str("source"),
            Layer::Condition(name) => write!(f, "condition:{name}"),
            Layer::Band(nm) => write!(f, "band:{nm}"),
        }
    }
}

/// Runs `render`.
pub fn run(global: &GlobalArgs, args: &RenderArgs) -> Result<()> {
    let map = super::connect(global)?.latest_map()?;
    eprintln!("rendering {} layer of map #{} ...", args.layer, map.header.sequence);
    write_png(&map, &args.layer, args.scale, &args.output)?;
    println!("wrote {}", args.output.display());
    Ok(())
}

/// Renders `layer` of `map` at `scale` pixels per cell and writes it as a PNG to `path`.
pub fn write_png(map: &MapCopy, layer: &Layer, scale: u32, path: &Path) -> Result<()> {
    let image = render_image(map, layer, scale)?;
    image.save(path).with_context(|| format!("cannot write {}", path.display()))
}

/// Registers the embedded DejaVu Sans as plotters' sans-serif font (once per process).
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_err() {
            tracing::warn!("the embedded DejaVu font did not load; text will be missing");
        }
    });
}

/// The plot's pixel size for `map` at `scale` pixels per cell.
fn plot_size(map: &MapCopy, scale: u32) -> Result<(u32, u32)> {
    let (w, h) = (map.header.width.saturating_mul(scale), map.header.height.saturating_mul(scale));
    if w == 0 || h == 0 {
        bail!("the map is empty ({}×{} cells)", map.header.width, map.header.height);
    }
    if w > MAX_EDGE || h > MAX_EDGE {
        bail!("{w}×{h} px is too large: lower --scale (at most {MAX_EDGE} px an edge)");
    }
    Ok((w, h))
}

/// Renders `layer` of `map` into an RGB image: the plot on the left, the legend on the right
/// (its left edge at `width - LEGEND_WIDTH`).
pub fn render_image(map: &MapCopy, layer: &Layer, scale: u32) -> Result<RgbImage> {
    register_font();
    let paint = Paint::new(map, layer)?;
    let (plot_w, plot_h) = plot_size(map, scale)?;
    let (width, height) = (LEFT + plot_w + RIGHT + LEGEND_WIDTH, TOP + plot_h.max(MIN_PLOT) + BOTTOM);
    let mut buffer = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let (left, legend) = root.split_horizontally(LEFT + plot_w + RIGHT);
        let (plot_area, _) = left.split_vertically(TOP + plot_h + BOTTOM);
        draw_plot(&plot_area, map, &paint, layer)?;
        paint.draw_legend(&legend, map)?;
        root.present().map_err(draw_error)?;
    }
    RgbImage::from_raw(width, height, buffer).ok_or_else(|| anyhow!("bitmap size mismatch"))
}

/// A plotters error as an `anyhow` error (plotters' errors are not `Send + Sync`).
pub fn draw_error<E: std::error::Error>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e}")
}

/// Draws `chart`'s series labels at `position` in `size` pt, on a white box with a black
/// border (every chart's legend).
pub fn draw_series_labels<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    size: u32,
) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font((FONT, size))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(draw_error)
}

/// Draws the cells, axes and robot.
fn draw_plot(area: &DrawingArea<BitMapBackend, Shift>, map: &MapCopy, paint: &Paint, layer: &Layer) -> Result<()> {
    let (x0, x1, y0, y1) = map.extent();
    // The title goes top-left rather than as a centred chart caption, which a narrow map
    // would clip.
    text(area, &format!("terraspec map #{}: {layer}", map.header.sequence), (10, 10), 20)?;
    let mut chart = ChartBuilder::on(area)
        .margin_top(TOP - 10)
        .margin_right(RIGHT)
        .x_label_area_size(BOTTOM - 10)
        .y_label_area_size(LEFT - 10)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels((area.dim_in_pixel().0 / TICK_SPACING).max(2) as usize)
        .y_labels((area.dim_in_pixel().1 / TICK_SPACING).max(2) as usize)
        .x_label_formatter(&|v| format!("{v:.1}"))
        .y_label_formatter(&|v| format!("{v:.1}"))
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_error)?;
    let res = f64::from(map.header.resolution);
    let cells = map.cells.iter().enumerate().map(|(i, _)| {
        let (cx, cy) = map.header.cell_centre(i);
        let (r, g, b) = paint.colour(map, i);
        Rectangle::new([(cx - res / 2.0, cy - res / 2.0), (cx + res / 2.0, cy + res / 2.0)], RGBColor(r, g, b).filled())
    });
    chart.draw_series(cells).map_err(draw_error)?;
    let h = &map.header;
    let arrow = 0.08 * (x1 - x0).max(y1 - y0);
    let tip = (h.robot_x + arrow * h.robot_yaw.cos(), h.robot_y + arrow * h.robot_yaw.sin());
    let barb = |turn: f64| {
        let a = h.robot_yaw + turn;
        (tip.0 + 0.35 * arrow * a.cos(), tip.1 + 0.35 * arrow * a.sin())
    };
    let stroke = BLACK.stroke_width(3);
    for segment in [[(h.robot_x, h.robot_y), tip], [tip, barb(2.6)], [tip, barb(-2.6)]] {
        chart.draw_series(LineSeries::new(segment, stroke)).map_err(draw_error)?;
    }
    chart.draw_series([Circle::new((h.robot_x, h.robot_y), 6, WHITE.filled())]).map_err(draw_error)?;
    chart.draw_series([Circle::new((h.robot_x, h.robot_y), 6, BLACK.stroke_width(2))]).map_err(draw_error)?;
    Ok(())
}

/// How cells are coloured: by class, by friction provenance, or by a scalar through the
/// colour map.
enum Paint {
    /// Class palette.
    Class,
    /// Measured, corrected or as the model gave it.
    Provenance,
    /// Own, remote or both.
    Source,
    /// A scalar per cell (`None` = unobserved) mapped from `lo..hi`.
    Scalar { values: Vec<Option<f32>>, lo: f32, hi: f32, label: String },
}

impl Paint {
    fn new(map: &MapCopy, layer: &Layer) -> Result<Self> {
        let observed = |f: &dyn Fn(usize) -> f32| -> Vec<Option<f32>> {
            map.cells.iter().enumerate().map(|(i, c)| c.is_observed().then(|| f(i))).collect()
        };
        let (values, fixed, label) = match layer {
            Layer::Class => return Ok(Paint::Class),
            Layer::Measured => return Ok(Paint::Provenance),
            Layer::Source => return Ok(Paint::Source),
            Layer::Friction => (observed(&|i| map.cells[i].friction_mean), true, "friction coefficient".into()),
            Layer::Confidence => (observed(&|i| map.cells[i].confidence), true, "confidence".into()),
            Layer::Novelty => (
                observed(&|i| map.cells[i].novelty),
                false,
                "novelty (v2 model: calibrated score; v1: RMS distance)".into(),
            ),
            Layer::Age => {
                let age = |i: usize| map.age_s(map.cells[i].last_observed_ns).unwrap_or(0.0) as f32;
                (observed(&age), false, "age (s)".into())
            }
            Layer::Evidence => (observed(&|i| map.cells[i].evidence), false, "class evidence".into()),
            Layer::Condition(name) => {
                let h = &map.header;
                let known: Vec<&str> = (0..h.condition_count as usize).map(|c| h.condition_name(c)).collect();
                if known.is_empty() {
                    bail!("the model has no condition head, so the map has no condition layer");
                }
                let c = known
                    .iter()
                    .position(|k| k == name)
                    .with_context(|| format!("the map has no condition '{name}': it has {}", known.join(", ")))?;
                (observed(&|i| map.cells[i].condition_probs[c]), true, format!("p({name})"))
            }
            &Layer::Band(nm) => {
                let spectra = map.spectra.as_ref().context("the daemon publishes no spectra, so no band layer")?;
                let (band, centre) = spectra.nearest_band(nm).context("the spectra have no bands")?;
                let value = |i: usize| spectra.value(i, band).unwrap_or(f32::NAN);
                (observed(&value), false, format!("reflectance at {centre:.0} nm"))
            }
        };
        let (lo, hi) = if fixed { (0.0, 1.0) } else { data_range(&values) };
        Ok(Paint::Scalar { values, lo, hi, label })
    }

    /// Colour of cell `i`.
    fn colour(&self, map: &MapCopy, i: usize) -> Rgb {
        let cell = &map.cells[i];
        match self {
            _ if !cell.is_observed() => palette::UNOBSERVED,
            Paint::Class if cell.class_id == NO_CLASS => palette::NO_CLASS,
            Paint::Class => palette::class_colour(cell.class_id.into()),
            Paint::Provenance if cell.provenance & provenance::MEASURED != 0 => palette::MEASURED,
            Paint::Provenance if cell.provenance & provenance::LEARNED != 0 => palette::LEARNED,
            Paint::Provenance if cell.provenance & provenance::CORRECTED != 0 => palette::CORRECTED,
            Paint::Provenance => palette::SEEN,
            Paint::Source => {
                match (cell.provenance & provenance::REMOTE != 0, cell.provenance & !provenance::REMOTE != 0) {
                    (true, true) => palette::OWN_AND_REMOTE,
                    (true, false) => palette::REMOTE,
                    _ => palette::OWN,
                }
            }
            Paint::Scalar { values, lo, hi, .. } => {
                values[i].map_or(palette::UNOBSERVED, |v| palette::colour_map((v - lo) / (hi - lo)))
            }
        }
    }

    fn draw_legend(&self, area: &DrawingArea<BitMapBackend, Shift>, map: &MapCopy) -> Result<()> {
        match self {
            Paint::Class => {
                let mut entries: Vec<(String, Rgb)> =
                    map.class_names().into_iter().enumerate().map(|(i, n)| (n, palette::class_colour(i))).collect();
                entries.push(("no class".into(), palette::NO_CLASS));
                entries.push(("unobserved".into(), palette::UNOBSERVED));
                draw_swatches(area, "class", &entries)
            }
            Paint::Provenance => {
                let entries = [
                    ("measured (contacts)".to_string(), palette::MEASURED),
                    ("learned by appearance".to_string(), palette::LEARNED),
                    ("corrected from contacts".to_string(), palette::CORRECTED),
                    ("model only".to_string(), palette::SEEN),
                    ("unobserved".to_string(), palette::UNOBSERVED),
                ];
                draw_swatches(area, "friction from", &entries)
            }
            Paint::Source => {
                let entries = [
                    ("own".to_string(), palette::OWN),
                    ("own and other robots'".to_string(), palette::OWN_AND_REMOTE),
                    ("other robots' only".to_string(), palette::REMOTE),
                    ("unobserved".to_string(), palette::UNOBSERVED),
                ];
                draw_swatches(area, "evidence", &entries)
            }
            Paint::Scalar { lo, hi, label, .. } => draw_colour_bar(area, label, *lo, *hi),
        }
    }
}

/// Min and max of the known finite values, widened when they coincide.
fn data_range(values: &[Option<f32>]) -> (f32, f32) {
    let finite = values.iter().flatten().copied().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    match (lo.is_finite(), hi > lo) {
        (true, true) => (lo, hi),
        (true, false) => (lo, lo + 1.0),
        _ => (0.0, 1.0),
    }
}

fn text(area: &DrawingArea<BitMapBackend, Shift>, s: &str, at: (i32, i32), size: u32) -> Result<()> {
    area.draw(&Text::new(s.to_string(), at, (FONT, size).into_font())).map_err(draw_error)
}

/// A titled list of colour swatches with names.
fn draw_swatches(area: &DrawingArea<BitMapBackend, Shift>, title: &str, entries: &[(String, Rgb)]) -> Result<()> {
    text(area, title, (10, TOP as i32), 17)?;
    for (k, (name, (r, g, b))) in entries.iter().enumerate() {
        let y = TOP as i32 + 28 + 24 * k as i32;
        area.draw(&Rectangle::new([(10, y), (28, y + 18)], RGBColor(*r, *g, *b).filled())).map_err(draw_error)?;
        area.draw(&Rectangle::new([(10, y), (28, y + 18)], BLACK.stroke_width(1))).map_err(draw_error)?;
        text(area, name, (36, y + 1), 15)?;
    }
    robot_key(area, TOP as i32 + 40 + 24 * entries.len() as i32)
}

/// A vertical colour bar from `lo` (bottom) to `hi` (top) with five tick labels.
fn draw_colour_bar(area: &DrawingArea<BitMapBackend, Shift>, label: &str, lo: f32, hi: f32) -> Result<()> {
    const BAR_H: i32 = 200;
    let top = TOP as i32 + 30;
    text(area, label, (10, TOP as i32), 15)?;
    for py in 0..BAR_H {
        let (r, g, b) = palette::colour_map(1.0 - py as f32 / (BAR_H - 1) as f32);
        area.draw(&Rectangle::new([(10, top + py), (38, top + py + 1)], RGBColor(r, g, b).filled()))
            .map_err(draw_error)?;
    }
    area.draw(&Rectangle::new([(10, top), (38, top + BAR_H)], BLACK.stroke_width(1))).map_err(draw_error)?;
    for k in 0..5 {
        let t = k as f32 / 4.0;
        let y = top + ((1.0 - t) * (BAR_H - 1) as f32) as i32;
        area.draw(&PathElement::new([(38, y), (44, y)], BLACK)).map_err(draw_error)?;
        text(area, &format!("{:.3}", lo + t * (hi - lo)), (48, y - 7), 13)?;
    }
    let (r, g, b) = palette::UNOBSERVED;
    let key = top + BAR_H + 20;
    area.draw(&Rectangle::new([(10, key), (28, key + 18)], RGBColor(r, g, b).filled())).map_err(draw_error)?;
    text(area, "unobserved", (36, key + 1), 15)?;
    robot_key(area, key + 34)
}

/// The robot marker's key.
fn robot_key(area: &DrawingArea<BitMapBackend, Shift>, y: i32) -> Result<()> {
    area.draw(&Circle::new((19, y + 9), 6, BLACK.stroke_width(2))).map_err(draw_error)?;
    text(area, "robot (arrow: heading)", (36, y + 1), 15)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layers_parse_and_print_round_trip() {
        for s in ["class", "friction", "confidence", "novelty", "age", "band:550"] {
            assert_eq!(s.parse::<Layer>().unwrap().to_string(), s);
        }
        assert_eq!("band:700nm".parse::<Layer>(), Ok(Layer::Band(700.0)));
        assert_eq!("condition:wet".parse::<Layer>(), Ok(Layer::Condition("wet".into())));
        assert_eq!("evidence".parse::<Layer>(), Ok(Layer::Evidence));
        assert!("condition:".parse::<Layer>().is_err());
        assert!("band:-3".parse::<Layer>().is_err());
        assert!("band:".parse::<Layer>().is_err());
        assert!("friction2".parse::<Layer>().is_err());
    }

    #[test]
    fn data_range_ignores_unknown_and_widens_flat_data() {
        assert_eq!(data_range(&[None, Some(0.2), Some(f32::NAN), Some(0.6)]), (0.2, 0.6));
        assert_eq!(data_range(&[Some(0.5), Some(0.5)]), (0.5, 1.5));
        assert_eq!(data_range(&[None]), (0.0, 1.0));
    }

    #[test]
    fn band_layer_without_spectra_is_a_clear_error() {
        let mut map = MapCopy::synthetic(4, 4, &["a"], 3);
        map.spectra = None;
        let err = render_image(&map, &Layer::Condition("wet".into()), 2).unwrap_err().to_string();
        assert!(err.contains("no condition head"), "{err}");
        let err = render_image(&map, &Layer::Band(500.0), 2).unwrap_err().to_string();
        assert!(err.contains("no spectra"), "{err}");
    }

    /// Writes `layer` of `map` as a PNG and decodes it again.
    fn png_round_trip(map: &MapCopy, layer: &Layer, scale: u32, test: &str) -> RgbImage {
        let path = std::env::temp_dir().join(format!("terraspec-render-{}-{test}-{layer}.png", std::process::id()));
        write_png(map, layer, scale, &path).unwrap();
        let image = image::open(&path).expect("a decodable PNG").to_rgb8();
        std::fs::remove_file(&path).unwrap();
        image
    }

    fn distinct_colours(image: &RgbImage, x0: u32, x1: u32) -> usize {
        let pixels = image.enumerate_pixels().filter(|(x, _, _)| (x0..x1).contains(x)).map(|(_, _, p)| p.0);
        pixels.collect::<std::collections::HashSet<_>>().len()
    }

    fn count(image: &RgbImage, (r, g, b): Rgb) -> usize {
        image.pixels().filter(|p| p.0 == [r, g, b]).count()
    }

    fn test_map() -> MapCopy {
        let mut map = MapCopy::synthetic(40, 30, &["asphalt", "grass", "gravel", "water"], 6);
        (map.header.robot_x, map.header.robot_y, map.header.robot_yaw) = (1.0, 0.5, 0.7);
        map
    }

    #[test]
    fn every_layer_renders_a_png_with_size_legend_and_content() {
        let map = test_map();
        for layer in ["class", "friction", "confidence", "novelty", "age", "evidence", "band:610"] {
            let image = png_round_trip(&map, &layer.parse().unwrap(), 4, "every");
            let (w, h) = image.dimensions();
            assert_eq!((w, h), (LEFT + 160 + RIGHT + LEGEND_WIDTH, TOP + MIN_PLOT + BOTTOM), "{layer}");
            let legend = distinct_colours(&image, w - LEGEND_WIDTH, w);
            assert!(legend >= 6, "{layer}: legend has only {legend} colours");
            let plot = distinct_colours(&image, LEFT, LEFT + 160);
            assert!(plot >= 5, "{layer}: plot has only {plot} colours");
            assert!(count(&image, palette::UNOBSERVED) >= 30 * 16 / 2, "{layer}: unobserved column not grey");
        }
    }

    #[test]
    fn class_layer_paints_each_class_in_its_palette_colour() {
        let image = png_round_trip(&test_map(), &Layer::Class, 4, "class");
        // Columns 1..10 are class 0, 10..20 class 1, and so on: at least 9 × 30 cells of 16 px,
        // less what the axes and robot cover; the legend swatch adds a few hundred.
        for class in 0..4 {
            let n = count(&image, palette::class_colour(class));
            assert!(n >= 9 * 30 * 16 / 2, "class {class}: {n} px");
        }
        assert_eq!(count(&image, palette::class_colour(4)), 0, "an unused class colour appears");
    }

    #[test]
    fn friction_layer_follows_the_colour_map() {
        let map = test_map();
        let image = png_round_trip(&map, &Layer::Friction, 4, "friction");
        let bottom = palette::colour_map(map.cells[1].friction_mean);
        let top = palette::colour_map(map.cells[29 * 40 + 1].friction_mean);
        assert!(count(&image, bottom) >= 39 * 16 / 2, "bottom row");
        assert!(count(&image, top) >= 39 * 16 / 2, "top row");
    }

    #[test]
    fn oversized_renders_are_refused() {
        let map = MapCopy::synthetic(200, 10, &["a"], 0);
        assert!(render_image(&map, &Layer::Class, 64).unwrap_err().to_string().contains("lower --scale"));
    }
}
