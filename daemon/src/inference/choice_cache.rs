//! Remembering the provider check's choice, so that a start on the same machine, model and
//! runtimes builds only the chosen provider instead of timing every candidate.
//!
//! The key is the SHA-256 of everything the choice depends on: the CPU (vendor, family,
//! model and feature flags from `/proc/cpuinfo`), the model's SHA-256, the check batch, the
//! runtimes' pinned versions and the candidates' libraries, and every `[inference]` setting
//! that changes a time or the agreement rule. Whatever changes one of them changes the key,
//! so a stale entry is never found; outputs on the same CPU, model and libraries are
//! deterministic, so a remembered agreement still holds. The file is JSON, one entry per
//! key, replaced with an atomic rename; one that cannot be read or written costs a warning
//! and a full check, never the start.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use terraspec_core::config::sections::{ChoiceCache, Inference};
use terraspec_core::error_chain::Chain;
use terraspec_ipc::stats::{CandidateOutcome, InferencePrecision, InferenceProvider};

use crate::inference::model::ModelInfo;
use crate::inference::provider_check::CheckReport;
use crate::inference::providers::Backend;
use crate::inference::runtime_library::{cache_dir, hex, ORT_VERSION};
use crate::inference::{ep_plugin, openvino_runtime};

/// File name of the default cache, in the per-user cache folder.
pub const FILE_NAME: &str = "provider-choices.json";

/// Oldest entries beyond this many are dropped when a new one is written.
const MAX_ENTRIES: usize = 64;

/// One check's outcome, as remembered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Remembered {
    /// What the key was made of, for a reader of the file.
    pub described: String,
    /// The chosen provider's [`Backend::label`].
    pub chosen: String,
    /// Every candidate's report, the CPU EP's first.
    pub reports: Vec<RememberedReport>,
}

/// A [`CheckReport`] in the file (wire values for the enums).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RememberedReport {
    provider: u32,
    precision: u32,
    patches: usize,
    per_patch_us: f64,
    spectrum_mse_delta: f64,
    class_agreement: f64,
    outcome: u32,
}

impl From<&CheckReport> for RememberedReport {
    fn from(r: &CheckReport) -> Self {
        RememberedReport {
            provider: r.provider as u32,
            precision: r.precision as u32,
            patches: r.patches,
            per_patch_us: r.per_patch_us,
            spectrum_mse_delta: r.spectrum_mse_delta,
            class_agreement: r.class_agreement,
            outcome: r.outcome as u32,
        }
    }
}

impl RememberedReport {
    fn report(&self) -> CheckReport {
        CheckReport {
            provider: InferenceProvider::from_wire(self.provider).unwrap_or_default(),
            precision: InferencePrecision::from_wire(self.precision).unwrap_or_default(),
            patches: self.patches,
            per_patch_us: self.per_patch_us,
            spectrum_mse_delta: self.spectrum_mse_delta,
            class_agreement: self.class_agreement,
            outcome: CandidateOutcome::from_wire(self.outcome).unwrap_or_default(),
        }
    }
}

impl Remembered {
    /// The reports as the engine keeps them.
    pub fn reports(&self) -> Vec<CheckReport> {
        self.reports.iter().map(RememberedReport::report).collect()
    }
}

/// The cache file and this start's key in it.
#[derive(Debug)]
pub struct Choices {
    file: Option<PathBuf>,
    key: String,
    described: String,
}

impl Choices {
    /// The key of this start, in the file `cfg.choice_cache` names (none when it is off).
    pub fn new(cfg: &Inference, info: &ModelInfo, check_batch: &Path, candidates: &[Backend]) -> Choices {
        Self::keyed(cfg, &info.model_id, check_batch, candidates)
    }

    fn keyed(cfg: &Inference, model_id: &[u8], check_batch: &Path, candidates: &[Backend]) -> Choices {
        let file = match &cfg.choice_cache {
            ChoiceCache::Off => None,
            ChoiceCache::Default => Some(cache_dir().join(FILE_NAME)),
            ChoiceCache::File(path) => Some(path.clone()),
        };
        let described = describe(cfg, model_id, check_batch, candidates, &cpu_identity());
        Choices { file, key: hex(&Sha256::digest(described.as_bytes())), described }
    }

    /// The remembered outcome for this key, if any.
    pub fn lookup(&self) -> Option<Remembered> {
        let file = self.file.as_ref()?;
        read(file).remove(&self.key)
    }

    /// Remembers that `chosen` won with `reports`; a failure to write is a warning.
    pub fn remember(&self, chosen: &Backend, reports: &[CheckReport]) {
        let Some(file) = &self.file else { return };
        let mut entries = read(file);
        let entry = Remembered {
            described: self.described.clone(),
            chosen: chosen.label(),
            reports: reports.iter().map(RememberedReport::from).collect(),
        };
        entries.insert(self.key.clone(), entry);
        while entries.len() > MAX_ENTRIES {
            let Some(first) = entries.keys().next().cloned() else { break };
            entries.remove(&first);
        }
        if let Err(e) = write(file, &entries) {
            tracing::warn!(file = %file.display(), error = %Chain(&*e), "cannot remember the provider choice");
        }
    }
}

/// The entries of `file`; none when it is absent or unreadable (a warning for the latter).
fn read(file: &Path) -> BTreeMap<String, Remembered> {
    let text = match fs::read_to_string(file) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return BTreeMap::new(),
        Err(e) => {
            tracing::warn!(file = %file.display(), error = %e, "cannot read the provider choices; checking again");
            return BTreeMap::new();
        }
    };
    serde_json::from_str(&text).unwrap_or_else(|e| {
        tracing::warn!(file = %file.display(), error = %e, "provider choices unreadable; checking again");
        BTreeMap::new()
    })
}

fn write(file: &Path, entries: &BTreeMap<String, Remembered>) -> Result<(), Box<dyn std::error::Error>> {
    if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir)?;
    }
    let partial = file.with_extension(format!("json.{}", std::process::id()));
    fs::write(&partial, serde_json::to_string_pretty(entries)?)?;
    fs::rename(&partial, file)?;
    Ok(())
}

/// The CPU as `/proc/cpuinfo`'s first processor describes it (vendor, family, model,
/// flags), or the architecture where that file cannot be read.
fn cpu_identity() -> String {
    let Ok(text) = fs::read_to_string("/proc/cpuinfo") else { return std::env::consts::ARCH.to_string() };
    let first = text.split("\n\n").next().unwrap_or_default();
    first
        .lines()
        .filter_map(|l| l.split_once(':'))
        .filter(|(k, _)| matches!(k.trim(), "vendor_id" | "cpu family" | "model" | "flags"))
        .map(|(k, v)| format!("{}={}", k.trim(), v.trim()))
        .collect::<Vec<_>>()
        .join("; ")
}

/// Everything the choice depends on, as one text.
fn describe(cfg: &Inference, model_id: &[u8], check_batch: &Path, candidates: &[Backend], cpu: &str) -> String {
    let batch_bytes = fs::metadata(check_batch).map_or(0, |m| m.len());
    let candidates: Vec<String> = candidates.iter().map(|b| format!("{b:?}")).collect();
    format!(
        "cpu: {cpu}\nmodel: {}\ncheck batch: {} ({batch_bytes} bytes)\nruntimes: onnxruntime {ORT_VERSION}, {}, {}\n\
         candidates: {}\nsettings: provider {}, openvino-precision {}, intra-threads {}, sessions {}, \
         optimization-level {}, max-batch {}, check-max-spectrum-mse {:e}, check-min-class-agreement {}",
        hex(model_id),
        check_batch.display(),
        ep_plugin::WHEEL.requirement,
        openvino_runtime::WHEEL.requirement,
        candidates.join(", "),
        cfg.provider.name(),
        cfg.openvino_precision.name(),
        cfg.intra_threads,
        cfg.sessions,
        cfg.optimization_level,
        cfg.max_batch,
        cfg.check_max_spectrum_mse,
        cfg.check_min_class_agreement,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const MODEL: [u8; 16] = [7; 16];

    fn report(provider: InferenceProvider, outcome: CandidateOutcome) -> CheckReport {
        CheckReport {
            provider,
            precision: InferencePrecision::Fp32,
            patches: 512,
            per_patch_us: 1234.5,
            spectrum_mse_delta: 3e-9,
            class_agreement: 1.0,
            outcome,
        }
    }

    #[test]
    fn every_setting_that_changes_the_choice_changes_the_key() {
        let cfg = Inference::default();
        let of = |cfg: &Inference, model: &[u8], batch: &str, candidates: &[Backend], cpu: &str| {
            describe(cfg, model, Path::new(batch), candidates, cpu)
        };
        let cpu = [Backend::Cpu];
        let base = of(&cfg, &MODEL, "b.png", &cpu, "flags=avx2");
        let variants = [
            of(&Inference { max_batch: 16, ..cfg.clone() }, &MODEL, "b.png", &cpu, "flags=avx2"),
            of(&Inference { intra_threads: 1, ..cfg.clone() }, &MODEL, "b.png", &cpu, "flags=avx2"),
            of(&cfg, &[8; 16], "b.png", &cpu, "flags=avx2"),
            of(&cfg, &MODEL, "c.png", &cpu, "flags=avx2"),
            of(&cfg, &MODEL, "b.png", &[Backend::Cpu, Backend::Cuda], "flags=avx2"),
            of(&cfg, &MODEL, "b.png", &cpu, "flags=avx2 avx512bf16"),
        ];
        for v in &variants {
            assert_ne!(&base, v);
        }
        assert!(cpu_identity().contains("flags=") || !Path::new("/proc/cpuinfo").exists());
    }

    #[test]
    fn a_remembered_choice_is_found_under_its_key_only_and_a_broken_file_is_no_choice() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("sub").join(FILE_NAME);
        let cfg = Inference { choice_cache: ChoiceCache::File(file.clone()), ..Inference::default() };
        let choices = Choices::keyed(&cfg, &MODEL, Path::new("b.png"), &[]);
        assert_eq!(choices.lookup(), None);
        let reports = [
            report(InferenceProvider::Cpu, CandidateOutcome::Slower),
            report(InferenceProvider::OpenVinoDirect, CandidateOutcome::Chosen),
        ];
        let chosen = Backend::OpenVinoDirect { library: "lib".into(), precision: InferencePrecision::Fp32 };
        choices.remember(&chosen, &reports);
        let found = choices.lookup().unwrap();
        assert_eq!((found.chosen.as_str(), found.reports()), ("openvino_direct_fp32", reports.to_vec()));
        let other = Choices::keyed(&Inference { max_batch: 8, ..cfg.clone() }, &MODEL, Path::new("b.png"), &[]);
        assert_eq!(other.lookup(), None, "another key");
        fs::write(&file, "{ not json").unwrap();
        assert_eq!(choices.lookup(), None, "a broken file is a miss");
        let off = Choices::keyed(&Inference { choice_cache: ChoiceCache::Off, ..cfg }, &MODEL, Path::new("b.png"), &[]);
        off.remember(&chosen, &reports);
        assert_eq!(off.lookup(), None);
    }
}
