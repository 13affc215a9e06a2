//! `terraspec query X Y`: one cell of the live map, as text or as a JSON record.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use terraspec_ipc::map::{cell_flags, condition_evidence, provenance, NO_CLASS, NO_CONDITION};
use terraspec_ipc::query::{QueryRequest, QueryResponse, QueryStatus};
use terraspec_ipc::MAX_BANDS;

use crate::cli::{GlobalArgs, QueryArgs};
use terraspec_eval::MapCopy;

/// How many classes the text output names.
const TOP_CLASSES: usize = 3;

/// Runs `query`.
pub fn run(global: &GlobalArgs, args: &QueryArgs) -> Result<()> {
    if args.fleet {
        return ask_fleet(global, args);
    }
    let conn = super::connect(global)?;
    let map = conn.latest_map()?;
    let response = conn.query(QueryRequest::world(args.x, args.y))?;
    let record = QueryRecord::new(args.x, args.y, &response, &map)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&record)?);
    } else {
        print!("{}", record.to_text());
    }
    Ok(())
}

/// `query --fleet`: runs `terraspec-fleet query` (beside this binary, so the CLI itself
/// links no network code) and passes its answer and exit code on.
fn ask_fleet(global: &GlobalArgs, args: &QueryArgs) -> Result<()> {
    let bin = std::env::current_exe()?.with_file_name("terraspec-fleet");
    anyhow::ensure!(bin.is_file(), "{} is not built: `cargo build --release -p terraspec-fleet`", bin.display());
    let mut cmd = std::process::Command::new(&bin);
    if let Some(config) = &args.fleet_config {
        cmd.arg("--config").arg(config);
    }
    cmd.args(["query", &args.x.to_string(), &args.y.to_string(), "--timeout-ms"]);
    cmd.arg(global.timeout.as_millis().to_string());
    let status = cmd.status().with_context(|| format!("running {}", bin.display()))?;
    match status.code() {
        Some(0) => Ok(()),
        Some(code) => std::process::exit(code),
        None => anyhow::bail!("{} was killed", bin.display()),
    }
}

/// Fails with a clear message unless the daemon answered with a cell.
pub fn check_status(x: f64, y: f64, response: &QueryResponse, map: &MapCopy) -> Result<()> {
    match QueryStatus::from_wire(response.status) {
        Some(QueryStatus::Ok) => Ok(()),
        Some(QueryStatus::OutsideMap) => {
            let (x0, x1, y0, y1) = map.extent();
            bail!("({x}, {y}) lies outside the map window x {x0:.2}..{x1:.2}, y {y0:.2}..{y1:.2} m")
        }
        Some(QueryStatus::BadRequest) => bail!("the daemon rejected the query for ({x}, {y}) as malformed"),
        None => bail!("the daemon answered with unknown status {}", response.status),
    }
}

/// A class and its fused probability.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassProbability {
    /// Class name.
    pub name: String,
    /// Fused probability.
    pub probability: f32,
}

/// One spectral band of the cell.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Band {
    /// Band centre (nm), when the daemon published wavelengths.
    pub wavelength_nm: Option<f32>,
    /// Fused reflectance.
    pub reflectance: f32,
    /// Its standard deviation.
    pub std: f32,
}

/// Everything known about one cell, as printed by `query --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QueryRecord {
    /// Requested map-frame x (m).
    pub x: f64,
    /// Requested map-frame y (m).
    pub y: f64,
    /// Cell centre x (m).
    pub centre_x: f64,
    /// Cell centre y (m).
    pub centre_y: f64,
    /// Snapshot index.
    pub index: u32,
    /// Map sequence answered from.
    pub map_sequence: u64,
    /// Argmax class, `None` when unobserved.
    pub class: Option<String>,
    /// Its id.
    pub class_id: Option<u8>,
    /// All classes, most probable first.
    pub probabilities: Vec<ClassProbability>,
    /// Fused friction coefficient.
    pub friction_mean: f32,
    /// Its standard deviation.
    pub friction_std: f32,
    /// Probability of the argmax class.
    pub confidence: f32,
    /// Distance to the nearest class prototype.
    pub novelty: f32,
    /// Fused observations.
    pub observations: u32,
    /// Argmax surface condition, `None` while the model has no condition head.
    pub condition: Option<String>,
    /// Every condition's probability, most probable first (empty without a condition head).
    pub condition_probabilities: Vec<ClassProbability>,
    /// What decided the condition: `head`, `change`, `neighbours`, `wheels` (empty without
    /// a condition).
    pub condition_evidence: Vec<&'static str>,
    /// Stamp since which the condition has held (ns), 0 if unknown.
    pub condition_since_ns: u64,
    /// Total class evidence (quality-weighted, forgotten observation count).
    pub evidence: f32,
    /// Where the values came from: `seen`, `measured`, `corrected`, `restored`, `learned`,
    /// `remote`.
    pub provenance: Vec<&'static str>,
    /// At least one observation.
    pub observed: bool,
    /// Far from every prototype.
    pub novel: bool,
    /// A condition shift was confirmed recently.
    pub shifted: bool,
    /// Not observed for longer than the staleness age.
    pub stale: bool,
    /// Seconds since the last observation (map stamp clock).
    pub age_s: Option<f64>,
    /// Seconds since the last confirmed condition shift.
    pub last_shift_age_s: Option<f64>,
    /// Stamp of the last observation (ns).
    pub last_observed_ns: u64,
    /// Stamp of the last condition shift (ns).
    pub last_shift_ns: u64,
    /// Wheel-contact samples fused into the cell since it was first touched.
    pub measurements: u32,
    /// Samples behind the measured friction in use (0 when none counts any more).
    pub measured_evidence: f32,
    /// Seconds since the last contact sample (map stamp clock), `None` if never.
    pub measured_age_s: Option<f64>,
    /// Stamp of the last contact sample (ns), 0 if never.
    pub last_measured_ns: u64,
    /// Fused spectrum with its uncertainty.
    pub spectrum: Vec<Band>,
}

impl QueryRecord {
    /// Builds the record from a daemon answer and the map it was taken from (class names,
    /// stamp and wavelengths live in the map's headers).
    pub fn new(x: f64, y: f64, response: &QueryResponse, map: &MapCopy) -> Result<Self> {
        check_status(x, y, response, map)?;
        let cell = &response.cell;
        let mut probabilities: Vec<ClassProbability> = (0..map.class_count())
            .map(|i| ClassProbability { name: map.header.class_name(i).into(), probability: cell.class_probs[i] })
            .collect();
        probabilities.sort_by(|a, b| b.probability.total_cmp(&a.probability));
        let known = cell.is_observed() && cell.class_id != NO_CLASS;
        let conditions = (map.header.condition_count as usize).min(terraspec_ipc::MAX_CONDITIONS);
        let mut condition_probabilities: Vec<ClassProbability> = (0..conditions)
            .map(|i| ClassProbability {
                name: map.header.condition_name(i).into(),
                probability: cell.condition_probs[i],
            })
            .collect();
        condition_probabilities.sort_by(|a, b| b.probability.total_cmp(&a.probability));
        let condition = (cell.condition_id != NO_CONDITION && usize::from(cell.condition_id) < conditions)
            .then(|| map.header.condition_name(cell.condition_id.into()).to_string());
        let evidence_names = [
            (condition_evidence::HEAD, "head"),
            (condition_evidence::CHANGE, "change"),
            (condition_evidence::NEIGHBOURS, "neighbours"),
            (condition_evidence::WHEELS, "wheels"),
        ];
        let names = |bits: u8, table: &[(u8, &'static str)]| -> Vec<&'static str> {
            table.iter().filter(|(bit, _)| bits & bit != 0).map(|(_, name)| *name).collect()
        };
        let wavelengths = map.spectra.as_ref().map(|s| s.wavelengths().to_vec()).unwrap_or_default();
        let bands = (response.band_count as usize).min(MAX_BANDS);
        let spectrum = (0..bands)
            .map(|b| Band {
                wavelength_nm: wavelengths.get(b).copied(),
                reflectance: response.spectrum[b],
                std: response.spectrum_std[b],
            })
            .collect();
        Ok(QueryRecord {
            x,
            y,
            centre_x: response.centre_x,
            centre_y: response.centre_y,
            index: response.index,
            map_sequence: response.map_sequence,
            class: known.then(|| map.header.class_name(cell.class_id.into()).to_string()),
            class_id: known.then_some(cell.class_id),
            probabilities,
            friction_mean: cell.friction_mean,
            friction_std: cell.friction_std,
            confidence: cell.confidence,
            novelty: cell.novelty,
            observations: cell.observations,
            condition,
            condition_probabilities,
            condition_evidence: names(cell.condition_evidence, &evidence_names),
            condition_since_ns: cell.condition_since_ns,
            evidence: cell.evidence,
            provenance: names(cell.provenance, &provenance::NAMES),
            observed: cell.is_observed(),
            novel: cell.flags & cell_flags::NOVEL != 0,
            shifted: cell.flags & cell_flags::SHIFTED != 0,
            stale: cell.flags & cell_flags::STALE != 0,
            age_s: map.age_s(cell.last_observed_ns),
            last_shift_age_s: map.age_s(cell.last_shift_ns),
            last_observed_ns: cell.last_observed_ns,
            last_shift_ns: cell.last_shift_ns,
            measurements: cell.measurements,
            measured_evidence: cell.measured_evidence,
            measured_age_s: map.age_s(cell.last_measured_ns),
            last_measured_ns: cell.last_measured_ns,
            spectrum,
        })
    }

    /// The human-readable form.
    pub fn to_text(&self) -> String {
        let mut out = format!(
            "cell      ({:.2}, {:.2}) m, index {}, map #{}\n",
            self.centre_x, self.centre_y, self.index, self.map_sequence
        );
        if !self.observed {
            out.push_str("          not observed yet\n");
            return out;
        }
        let top: Vec<String> = self
            .probabilities
            .iter()
            .take(TOP_CLASSES)
            .map(|p| format!("{} {:.0}%", p.name, 100.0 * p.probability))
            .collect();
        let mut flags: Vec<&str> = Vec::new();
        flags.extend(self.novel.then_some("novel"));
        flags.extend(self.shifted.then_some("shifted"));
        flags.extend(self.stale.then_some("stale"));
        out += &format!("class     {}  [{}]\n", self.class.as_deref().unwrap_or("none"), top.join(", "));
        out += &format!("friction  {:.3} ± {:.3}\n", self.friction_mean, self.friction_std);
        if let Some(condition) = &self.condition {
            let all: Vec<String> = self
                .condition_probabilities
                .iter()
                .map(|p| format!("{} {:.0}%", p.name, 100.0 * p.probability))
                .collect();
            let from = if self.condition_evidence.is_empty() {
                String::new()
            } else {
                format!("  (from {})", self.condition_evidence.join(", "))
            };
            out += &format!("condition {condition}  [{}]{from}\n", all.join(", "));
        }
        out += &format!("evidence  {:.2} ({})\n", self.evidence, self.provenance.join(", "));
        out += &format!("confidence {:.2}, novelty {:.3}{}\n", self.confidence, self.novelty, flag_text(&flags));
        out += &format!("observed  {} times, {} ago\n", self.observations, seconds(self.age_s));
        if self.measurements > 0 {
            let state = if self.provenance.contains(&"measured") {
                format!("in use ({:.0} samples)", self.measured_evidence)
            } else {
                "no longer used (a shift or a newer view contradicts it)".into()
            };
            out += &format!(
                "contacts  {} samples, last {} ago, {state}\n",
                self.measurements,
                seconds(self.measured_age_s)
            );
        }
        out += &format!("shift     {}\n", self.last_shift_age_s.map_or("never".into(), |s| format!("{s:.1} s ago")));
        out += &format!("spectrum  {}\n", self.spectrum_summary());
        out
    }

    /// Band count, range, min/max/mean and a sparkline.
    fn spectrum_summary(&self) -> String {
        if self.spectrum.is_empty() {
            return "none".into();
        }
        let values: Vec<f32> = self.spectrum.iter().map(|b| b.reflectance).collect();
        let (min, max) = values.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        let mean = values.iter().sum::<f32>() / values.len() as f32;
        let range = match (self.spectrum.first().and_then(|b| b.wavelength_nm), self.spectrum.last()) {
            (Some(a), Some(Band { wavelength_nm: Some(b), .. })) => format!(" {a:.0}–{b:.0} nm"),
            _ => String::new(),
        };
        format!(
            "{} bands{range}: min {min:.3} max {max:.3} mean {mean:.3}  {}",
            values.len(),
            sparkline(&values, min, max)
        )
    }
}

fn flag_text(flags: &[&str]) -> String {
    if flags.is_empty() {
        String::new()
    } else {
        format!("  ({})", flags.join(", "))
    }
}

fn seconds(value: Option<f64>) -> String {
    value.map_or("?".into(), |s| format!("{s:.1} s"))
}

/// One block character per value, scaled from `min` (lowest) to `max` (highest).
fn sparkline(values: &[f32], min: f32, max: f32) -> String {
    const BLOCKS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];
    let span = (max - min).max(f32::EPSILON);
    values.iter().map(|v| BLOCKS[(((v - min) / span) * 7.0).round().clamp(0.0, 7.0) as usize]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(map: &MapCopy, index: usize) -> QueryResponse {
        let (centre_x, centre_y) = map.header.cell_centre(index);
        let mut r = QueryResponse {
            status: QueryStatus::Ok as u32,
            map_sequence: map.header.sequence,
            index: index as u32,
            band_count: 3,
            centre_x,
            centre_y,
            cell: map.cells[index],
            ..Default::default()
        };
        r.spectrum[..3].copy_from_slice(&[0.1, 0.5, 0.3]);
        r.spectrum_std[..3].copy_from_slice(&[0.01, 0.02, 0.03]);
        r
    }

    #[test]
    fn record_json_has_every_field_and_the_full_spectrum() {
        let map = MapCopy::synthetic(8, 4, &["asphalt", "grass"], 3);
        let (x, y) = map.header.cell_centre(13);
        let record = QueryRecord::new(x, y, &answer(&map, 13), &map).unwrap();
        let json: serde_json::Value = serde_json::to_value(&record).unwrap();
        for key in ["class", "probabilities", "friction_mean", "friction_std", "confidence", "novelty", "observations"]
        {
            assert!(json.get(key).is_some(), "missing {key}");
        }
        assert_eq!(json["class"], "grass");
        assert_eq!(json["probabilities"][0]["name"], "grass");
        assert_eq!(json["spectrum"].as_array().unwrap().len(), 3);
        assert_eq!(json["spectrum"][1]["wavelength_nm"], 450.0);
        assert!((json["spectrum"][2]["std"].as_f64().unwrap() - 0.03).abs() < 1e-6);
        assert!((json["age_s"].as_f64().unwrap() - 0.05).abs() < 1e-9, "column 5 is 50 ms old");
        assert!(json["last_shift_age_s"].is_null());
    }

    #[test]
    fn text_names_top_classes_and_draws_a_sparkline() {
        let map = MapCopy::synthetic(8, 4, &["asphalt", "grass"], 3);
        let text = QueryRecord::new(0.0, 0.0, &answer(&map, 9), &map).unwrap().to_text();
        assert!(text.contains("class     asphalt  [asphalt 70%, grass 30%]"), "{text}");
        assert!(text.contains("shift     never"), "{text}");
        assert!(text.contains("3 bands 400–500 nm: min 0.100 max 0.500 mean 0.300  ▁█▅"), "{text}");
    }

    #[test]
    fn provenance_and_condition_evidence_bits_are_named() {
        let mut map = MapCopy::synthetic(8, 4, &["asphalt", "grass"], 3);
        map.header.condition_count = 2;
        map.header.condition_names[0] = terraspec_ipc::encode_name("dry");
        map.header.condition_names[1] = terraspec_ipc::encode_name("icy");
        let mut response = answer(&map, 13);
        response.cell.provenance = provenance::SEEN | provenance::LEARNED | provenance::REMOTE;
        response.cell.condition_id = 1;
        response.cell.condition_probs[..2].copy_from_slice(&[0.25, 0.75]);
        response.cell.condition_evidence = condition_evidence::HEAD | condition_evidence::WHEELS;
        response.cell.condition_since_ns = 42;
        let record = QueryRecord::new(0.0, 0.0, &response, &map).unwrap();
        assert_eq!(record.provenance, ["seen", "learned", "remote"]);
        assert_eq!(
            (record.condition_evidence.as_slice(), record.condition_since_ns),
            (["head", "wheels"].as_slice(), 42)
        );
        let text = record.to_text();
        assert!(text.contains("condition icy  [icy 75%, dry 25%]  (from head, wheels)"), "{text}");
    }

    #[test]
    fn outside_the_map_is_an_error_naming_the_window() {
        let map = MapCopy::synthetic(8, 4, &["asphalt"], 0);
        let response = QueryResponse { status: QueryStatus::OutsideMap as u32, ..Default::default() };
        let err = QueryRecord::new(50.0, 0.0, &response, &map).unwrap_err().to_string();
        assert!(err.contains("outside the map window x -1.00..1.00"), "{err}");
    }
}
