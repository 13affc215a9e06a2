//! `terraspec spectrum X Y`: the cell's fused spectrum with a ±1σ band, over the prototypes
//! of its most probable classes.
//!
//! The prototypes are not part of the IPC contract; they come from the model file's
//! metadata (`--model`, default the shipped model), read without ONNX Runtime.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;
use terraspec_ipc::query::QueryRequest;

use super::query::QueryRecord;
use super::render::{draw_error, draw_series_labels, register_font, FONT};
use crate::cli::{GlobalArgs, SpectrumArgs};
use crate::palette;

/// Classes whose prototypes are overlaid.
const TOP_CLASSES: usize = 3;
/// Plot size (px): wide enough for 64 bands to stay readable.
const SIZE: (u32, u32) = (900, 560);

/// Runs `spectrum`.
pub fn run(global: &GlobalArgs, args: &SpectrumArgs) -> Result<()> {
    let conn = super::connect(global)?;
    let map = conn.latest_map()?;
    let record = QueryRecord::new(args.x, args.y, &conn.query(QueryRequest::world(args.x, args.y))?, &map)?;
    let (prototypes, note) = match load_prototypes(&args.model) {
        Ok(p) => (p, None),
        Err(e) => (Vec::new(), Some(format!("no prototypes: {e:#}"))),
    };
    let mut plot = SpectrumPlot::from_record(&record, &prototypes);
    plot.note = note;
    draw(&plot, &args.output)?;
    println!("wrote {}", args.output.display());
    Ok(())
}

/// The prototypes of `model` as `(class name, spectrum)` pairs in class-id order, read from
/// the model file's metadata (`terraspec.classes`, `terraspec.class_prototypes`).
pub fn load_prototypes(model: &Path) -> Result<Vec<(String, Vec<f32>)>> {
    Ok(terraspec_core::model_file::read_prototypes(model)?)
}

/// Everything the spectrum plot shows.
#[derive(Debug, Clone, PartialEq)]
pub struct SpectrumPlot {
    /// Caption.
    pub title: String,
    /// x of each band: wavelength (nm) when known, else the band index.
    pub x: Vec<f32>,
    /// Whether `x` holds wavelengths.
    pub x_is_nm: bool,
    /// Fused reflectance.
    pub mean: Vec<f32>,
    /// Its standard deviation.
    pub std: Vec<f32>,
    /// Prototypes to overlay: name, class id (for the colour), spectrum.
    pub prototypes: Vec<(String, usize, Vec<f32>)>,
    /// A remark shown in the legend (e.g. why prototypes are missing).
    pub note: Option<String>,
}

impl SpectrumPlot {
    /// Builds the plot of `record`, overlaying the prototypes (in class-id order, as from
    /// [`load_prototypes`]) of its top classes.
    pub fn from_record(record: &QueryRecord, prototypes: &[(String, Vec<f32>)]) -> Self {
        let mean: Vec<f32> = record.spectrum.iter().map(|b| b.reflectance).collect();
        let std = record.spectrum.iter().map(|b| b.std).collect();
        let nm: Option<Vec<f32>> = record.spectrum.iter().map(|b| b.wavelength_nm).collect();
        let x_is_nm = nm.as_ref().is_some_and(|w| !w.is_empty());
        let x = nm.filter(|_| x_is_nm).unwrap_or_else(|| (0..mean.len()).map(|b| b as f32).collect());
        let class = record.class.as_deref().unwrap_or("unobserved");
        let title = format!("cell ({:.2}, {:.2}) m: {class}", record.centre_x, record.centre_y);
        let prototypes = top_prototypes(record, prototypes, mean.len());
        SpectrumPlot { title, x, x_is_nm, mean, std, prototypes, note: None }
    }
}

/// The prototypes of the record's most probable classes, matched by name.
fn top_prototypes(
    record: &QueryRecord,
    prototypes: &[(String, Vec<f32>)],
    bands: usize,
) -> Vec<(String, usize, Vec<f32>)> {
    record
        .probabilities
        .iter()
        .filter(|p| p.probability > 0.0)
        .take(TOP_CLASSES)
        .filter_map(|p| {
            let id = prototypes.iter().position(|(name, _)| *name == p.name)?;
            let proto = Some(&prototypes[id].1).filter(|v| v.len() == bands)?;
            Some((format!("{} prototype ({:.0}%)", p.name, 100.0 * p.probability), id, proto.clone()))
        })
        .collect()
}

/// Draws `plot` to a PNG at `path`.
pub fn draw(plot: &SpectrumPlot, path: &Path) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let (x0, x1) = bounds(&plot.x);
    let top =
        plot.mean.iter().zip(&plot.std).map(|(m, s)| m + s).chain(plot.prototypes.iter().flat_map(|p| p.2.clone()));
    let y1 = top.fold(0.0f32, f32::max).max(0.1) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(&plot.title, (FONT, 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, 0f32..y1)
        .map_err(draw_error)?;
    let x_desc = if plot.x_is_nm { "wavelength (nm)" } else { "band" };
    chart
        .configure_mesh()
        .x_label_formatter(&|v| format!("{v:.0}"))
        .x_desc(x_desc)
        .y_desc("reflectance")
        .label_style((FONT, 13))
        .draw()
        .map_err(draw_error)?;
    let upper: Vec<(f32, f32)> =
        plot.x.iter().zip(plot.mean.iter().zip(&plot.std)).map(|(&x, (m, s))| (x, m + s)).collect();
    let lower = plot.x.iter().zip(plot.mean.iter().zip(&plot.std)).rev().map(|(&x, (m, s))| (x, (m - s).max(0.0)));
    let band = Polygon::new(upper.into_iter().chain(lower).collect::<Vec<_>>(), RGBColor(0x33, 0x33, 0x33).mix(0.2));
    chart
        .draw_series([band])
        .map_err(draw_error)?
        .label("±1σ")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 18, y + 5)], RGBColor(0x33, 0x33, 0x33).mix(0.2).filled()));
    for (name, id, proto) in &plot.prototypes {
        let (r, g, b) = palette::class_colour(*id);
        let style = RGBColor(r, g, b).stroke_width(2);
        let points: Vec<(f32, f32)> = plot.x.iter().copied().zip(proto.iter().copied()).collect();
        chart
            .draw_series(DashedLineSeries::new(points, 8, 5, style))
            .map_err(draw_error)?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], style));
    }
    let mean: Vec<(f32, f32)> = plot.x.iter().copied().zip(plot.mean.iter().copied()).collect();
    chart
        .draw_series(LineSeries::new(mean, BLACK.stroke_width(3)))
        .map_err(draw_error)?
        .label("fused spectrum")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK.stroke_width(3)));
    if let Some(note) = &plot.note {
        chart
            .draw_series([Circle::new((x0, 0.0), 0, WHITE)])
            .map_err(draw_error)?
            .label(note.as_str())
            .legend(|(x, y)| Circle::new((x, y), 0, WHITE));
    }
    draw_series_labels(&mut chart, SeriesLabelPosition::UpperLeft, 14)?;
    root.present().map_err(draw_error)?;
    Ok(())
}

/// The range of `x`, widened when it has fewer than two distinct values.
fn bounds(x: &[f32]) -> (f32, f32) {
    let (lo, hi) = x.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    if lo.is_finite() && hi > lo {
        (lo, hi)
    } else if lo.is_finite() {
        (lo - 1.0, lo + 1.0)
    } else {
        (0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::super::query::{Band, ClassProbability};
    use super::*;

    fn temp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("terraspec-spectrum-{}-{name}", std::process::id()))
    }

    fn record() -> QueryRecord {
        let probability = |name: &str, p: f32| ClassProbability { name: name.into(), probability: p };
        let band = |b: usize| Band {
            wavelength_nm: Some(400.0 + 100.0 * b as f32),
            reflectance: 0.2 + 0.05 * b as f32,
            std: 0.02,
        };
        QueryRecord {
            x: 1.0,
            y: 2.0,
            centre_x: 1.125,
            centre_y: 2.125,
            index: 0,
            map_sequence: 1,
            class: Some("grass".into()),
            class_id: Some(1),
            probabilities: vec![probability("grass", 0.8), probability("asphalt", 0.2), probability("water", 0.0)],
            friction_mean: 0.5,
            friction_std: 0.1,
            confidence: 0.8,
            novelty: 0.01,
            observations: 3,
            condition: Some("wet".into()),
            condition_probabilities: vec![probability("wet", 0.7), probability("dry", 0.3)],
            condition_evidence: vec!["head"],
            condition_since_ns: 0,
            evidence: 2.5,
            provenance: vec!["seen"],
            observed: true,
            novel: false,
            shifted: false,
            stale: false,
            age_s: Some(0.1),
            last_shift_age_s: None,
            last_observed_ns: 1,
            last_shift_ns: 0,
            measurements: 0,
            measured_evidence: 0.0,
            measured_age_s: None,
            last_measured_ns: 0,
            spectrum: (0..4).map(band).collect(),
        }
    }

    #[test]
    fn a_file_that_is_no_model_gives_an_error_naming_it() {
        let path = temp("not-a-model.onnx");
        std::fs::write(&path, b"\x0a\xff\xff garbage").unwrap();
        let err = load_prototypes(&path).unwrap_err().to_string();
        assert!(err.contains("not-a-model.onnx"), "{err}");
    }

    #[test]
    fn plot_overlays_prototypes_of_probable_classes_only() {
        let protos: Vec<(String, Vec<f32>)> =
            ["asphalt", "grass", "water"].iter().map(|n| (n.to_string(), vec![0.3; 4])).collect();
        let plot = SpectrumPlot::from_record(&record(), &protos);
        assert!(plot.x_is_nm);
        assert_eq!(plot.x, vec![400.0, 500.0, 600.0, 700.0]);
        let names: Vec<(&str, usize)> = plot.prototypes.iter().map(|(n, id, _)| (n.as_str(), *id)).collect();
        assert_eq!(names, vec![("grass prototype (80%)", 1), ("asphalt prototype (20%)", 0)]);
    }

    #[test]
    fn spectrum_png_shows_the_spectrum_and_prototype_colours() {
        let protos = vec![("asphalt".to_string(), vec![0.1; 4]), ("grass".to_string(), vec![0.4, 0.3, 0.35, 0.5])];
        let path = temp("plot.png");
        draw(&SpectrumPlot::from_record(&record(), &protos), &path).unwrap();
        let image = image::open(&path).unwrap().to_rgb8();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(image.dimensions(), SIZE);
        for class in [0, 1] {
            let (r, g, b) = palette::class_colour(class);
            assert!(image.pixels().filter(|p| p.0 == [r, g, b]).count() > 100, "prototype {class} missing");
        }
        assert!(image.pixels().filter(|p| p.0 == [0, 0, 0]).count() > 500, "no fused spectrum line");
    }
}
