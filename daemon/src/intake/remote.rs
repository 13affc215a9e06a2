//! Remote intake: other robots' evidence from `<prefix>/remote` (fed by `terraspec-fleet`),
//! judged field by field and handed to the map's remote layer, never to camera, pose or
//! contact intake.
//!
//! A message is refused whole for a foreign IPC version, a malformed header (unknown kind,
//! robot name, trust, a count beyond the payload), another model's classes, conditions or
//! spectrum bands (a message may carry no spectra), or another resolution; within a message each malformed cell is refused alone. Robots
//! beyond `remote.max-robots`, re-sent and older messages are refused by the map's remote
//! layer. Every refusal is counted by [`RemoteRejection`] reason; nothing is fused twice
//! and nothing local changes.

use terraspec_ipc::evidence::{EvidenceCell, EvidenceHeader, EvidenceKind, RemoteRejection, MAX_REMOTE_REJECTIONS};
use terraspec_ipc::map::MapHeader;
use terraspec_ipc::ports::{EvidenceReader, EvidenceRoute};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{IpcNode, OpenError};
use terraspec_ipc::IPC_VERSION;

use terraspec_map::remote::MessageId;
use terraspec_map::terrain_map::TerrainMap;

/// What remote intake saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RemoteCounters {
    /// Messages taken from the service (valid or not).
    pub received: u64,
    /// Cells fused into the remote layer.
    pub cells: u64,
    /// Messages or cells refused, by [`RemoteRejection`] reason.
    pub rejected: [u64; MAX_REMOTE_REJECTIONS],
    /// Receive calls that failed.
    pub receive_errors: u64,
}

impl RemoteCounters {
    fn reject(&mut self, reason: RemoteRejection, count: u64) {
        self.rejected[reason as usize] += count;
    }
}

/// What this daemon's map is: a remote message must match it.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalModel {
    /// Class and condition counts and names, as in the map header.
    header: MapHeader,
    /// The map's cell side (m).
    resolution: f32,
}

impl LocalModel {
    /// The model and resolution of a map published with `header`.
    pub fn new(header: &MapHeader, resolution: f32) -> Self {
        LocalModel { header: *header, resolution }
    }

    /// Why a message with `h` cannot be fused here, if it cannot.
    fn mismatch(&self, h: &EvidenceHeader) -> Option<RemoteRejection> {
        let (classes, conditions) = (self.header.class_count as usize, self.header.condition_count as usize);
        let same_model = h.class_count as usize == classes
            && h.condition_count as usize == conditions
            && h.class_names[..classes.min(h.class_names.len())] == self.header.class_names[..classes]
            && h.condition_names[..conditions.min(h.condition_names.len())] == self.header.condition_names[..conditions]
            && (h.band_count == 0 || h.band_count == self.header.band_count);
        if !same_model {
            return Some(RemoteRejection::Model);
        }
        let same_resolution = (h.resolution - self.resolution).abs() <= 1e-6 * self.resolution.max(1.0);
        (!same_resolution).then_some(RemoteRejection::Resolution)
    }
}

/// The daemon's side of `<prefix>/remote`.
pub struct RemoteIntake {
    reader: EvidenceReader,
    local: LocalModel,
    max_per_cycle: usize,
    /// The valid cells of one message (reused).
    valid: Vec<EvidenceCell>,
    /// Counters since start.
    pub counters: RemoteCounters,
}

impl RemoteIntake {
    /// Subscribes to `<prefix>/remote` for a map like `local`, taking at most
    /// `max_per_cycle` messages a cycle.
    pub fn open(node: &IpcNode, names: &ServiceNames, local: LocalModel, max_per_cycle: usize) -> Result<Self, OpenError> {
        let reader = EvidenceReader::open(node, names, EvidenceRoute::Remote)?;
        Ok(RemoteIntake { reader, local, max_per_cycle, valid: Vec::new(), counters: RemoteCounters::default() })
    }

    /// Takes the waiting messages (at most the per-cycle cap) into `map`'s remote layer at
    /// map time `now_ns`; returns the cells fused.
    pub fn drain(&mut self, map: &mut TerrainMap, now_ns: u64) -> u64 {
        let before = self.counters.cells;
        for _ in 0..self.max_per_cycle {
            let sample = match self.reader.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => break,
                Err(e) => {
                    self.counters.receive_errors += 1;
                    tracing::debug!(error = ?e, "receiving remote evidence failed");
                    break;
                }
            };
            self.counters.received += 1;
            take(&mut self.counters, &self.local, &mut self.valid, map, sample.user_header(), sample.payload(), now_ns);
        }
        self.counters.cells - before
    }
}

/// Judges one message (`header`, `payload`) and fuses what passes into `map`.
fn take(
    counters: &mut RemoteCounters,
    local: &LocalModel,
    valid: &mut Vec<EvidenceCell>,
    map: &mut TerrainMap,
    header: &EvidenceHeader,
    payload: &[EvidenceCell],
    now_ns: u64,
) {
    if header.version != IPC_VERSION {
        return counters.reject(RemoteRejection::Version, 1);
    }
    let robot = header.robot_name();
    let trust_ok = header.trust.is_finite() && header.trust > 0.0 && header.trust <= 1.0;
    let Some(kind) = header.kind().filter(|_| trust_ok && !robot.is_empty()) else {
        return counters.reject(RemoteRejection::Header, 1);
    };
    if kind == EvidenceKind::Forget {
        map.forget_remote(robot);
        return;
    }
    let count = header.cell_count as usize;
    if count > payload.len() || header.parts == 0 || header.part >= header.parts {
        return counters.reject(RemoteRejection::Header, 1);
    }
    if let Some(reason) = local.mismatch(header) {
        return counters.reject(reason, 1);
    }
    let (classes, conditions) = (header.class_count as usize, header.condition_count as usize);
    valid.clear();
    let bands = header.band_count as usize;
    valid.extend(payload[..count].iter().filter(|c| c.validate(classes, conditions, bands)));
    counters.reject(RemoteRejection::Cell, (count - valid.len()) as u64);
    let id = MessageId { robot, epoch: header.epoch, sequence: header.sequence, kind, part: header.part };
    match map.fuse_remote(&id, valid, bands > 0, header.trust, now_ns) {
        Ok((taken, outside)) => {
            counters.cells += u64::from(taken);
            counters.reject(RemoteRejection::OutOfWindow, u64::from(outside));
        }
        Err(reason) => counters.reject(reason, 1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_core::config::raw::{RawMap, RawRemote};
    use terraspec_ipc::encode_name;
    use terraspec_map::remote::{RemoteLayer, RemoteSettings};

    fn local() -> LocalModel {
        let mut header = MapHeader { class_count: 2, condition_count: 3, band_count: 3, ..MapHeader::default() };
        header.class_names[0] = encode_name("grass");
        header.class_names[1] = encode_name("asphalt");
        for (slot, name) in header.condition_names.iter_mut().zip(["dry", "wet", "icy"]) {
            *slot = encode_name(name);
        }
        LocalModel::new(&header, 0.25)
    }

    fn map() -> TerrainMap {
        let m = TerrainMap::new(&RawMap { resolution: 0.25, width: 8, height: 8 }, 3);
        let slots = m.window().len();
        m.with_remote(Some(RemoteLayer::new(slots, 3, RemoteSettings::from(&RawRemote::default()))))
    }

    fn header(robot: &str, sequence: u64, cells: usize) -> EvidenceHeader {
        let l = local();
        EvidenceHeader {
            sequence,
            epoch: 7,
            resolution: 0.25,
            cell_count: cells as u32,
            class_count: 2,
            condition_count: 3,
            class_names: l.header.class_names,
            condition_names: l.header.condition_names,
            robot: encode_name(robot),
            ..EvidenceHeader::default()
        }
    }

    fn cell(gx: i32, gy: i32) -> EvidenceCell {
        let mut c = EvidenceCell { gx, gy, friction_mean: 0.5, friction_std: 0.1, evidence: 2.0, observed_age_ms: 50, ..Default::default() };
        c.class_probs[..2].copy_from_slice(&[0.1, 0.9]);
        c.condition_probs[..3].copy_from_slice(&[1.0, 0.0, 0.0]);
        (c.class_id, c.condition_id) = (1, 0);
        c
    }

    fn run(map: &mut TerrainMap, h: EvidenceHeader, cells: &[EvidenceCell]) -> RemoteCounters {
        let mut counters = RemoteCounters::default();
        take(&mut counters, &local(), &mut Vec::new(), map, &h, cells, 1_000_000_000);
        counters
    }

    #[test]
    fn a_valid_message_is_fused_and_a_broken_cell_is_refused_alone() {
        let mut m = map();
        let mut bad = cell(1, 1);
        bad.friction_mean = f32::NAN;
        let counters = run(&mut m, header("a", 1, 3), &[cell(0, 0), bad, cell(500, 0)]);
        assert_eq!(counters.cells, 1);
        assert_eq!(counters.rejected[RemoteRejection::Cell as usize], 1);
        assert_eq!(counters.rejected[RemoteRejection::OutOfWindow as usize], 1);
        assert_eq!(m.changed_count(), 1);
    }

    #[test]
    fn each_malformed_header_is_refused_whole_and_counted_by_reason() {
        type Breaks = fn(&mut EvidenceHeader);
        let cases: [(Breaks, RemoteRejection); 9] = [
            (|h| h.version = 2, RemoteRejection::Version),
            (|h| h.kind = 9, RemoteRejection::Header),
            (|h| h.robot = [0; 32], RemoteRejection::Header),
            (|h| h.trust = 1.5, RemoteRejection::Header),
            (|h| h.cell_count = 99, RemoteRejection::Header),
            (|h| h.class_names[1] = encode_name("gravel"), RemoteRejection::Model),
            (|h| h.condition_count = 2, RemoteRejection::Model),
            (|h| h.band_count = 4, RemoteRejection::Model),
            (|h| h.resolution = 0.5, RemoteRejection::Resolution),
        ];
        for (breaks, reason) in cases {
            let mut m = map();
            let mut h = header("a", 1, 1);
            breaks(&mut h);
            let counters = run(&mut m, h, &[cell(0, 0)]);
            assert_eq!(counters.rejected[reason as usize], 1, "{reason:?}: {counters:?}");
            assert_eq!(counters.cells, 0);
            assert_eq!(m.changed_count(), 0, "{reason:?} changed the map");
        }
    }

    #[test]
    fn a_spectrum_past_the_messages_bands_is_a_broken_cell() {
        let mut m = map();
        let mut spectral = cell(0, 0);
        spectral.spectrum[..3].copy_from_slice(&[40, 80, 120]);
        let h = EvidenceHeader { band_count: 3, ..header("a", 1, 1) };
        assert_eq!(run(&mut m, h, &[spectral]).cells, 1);
        let counters = run(&mut m, header("a", 2, 1), &[spectral]);
        assert_eq!(counters.rejected[RemoteRejection::Cell as usize], 1, "bands in a message that announces none");
    }

    #[test]
    fn a_re_sent_message_is_stale_and_a_forget_clears_the_robots_cells() {
        let mut m = map();
        run(&mut m, header("a", 1, 1), &[cell(0, 0)]);
        let again = run(&mut m, header("a", 1, 1), &[cell(0, 0)]);
        assert_eq!(again.rejected[RemoteRejection::Stale as usize], 1);
        m.clear_changed();
        let forget = EvidenceHeader { kind: EvidenceKind::Forget as u32, ..header("a", 2, 0) };
        run(&mut m, forget, &[]);
        assert_eq!(m.changed_count(), 1, "the forgotten cell goes out as changed");
        assert_eq!(m.remote().unwrap().robots().count(), 0);
    }
}
