//! Evidence shared across a fleet: the daemon's **own** evidence out on `<prefix>/fleet/own`
//! (the cells its own camera and wheels taught it, never what it merged from others, so
//! nothing echoes around a fleet) and other robots' evidence in on `<prefix>/remote`. The
//! `terraspec-fleet` process sits between these services and the network; the daemon never
//! opens a socket.
//!
//! Both services carry `[`[`EvidenceCell`]`]` with an [`EvidenceHeader`]. Cells are named by
//! their world cell (`gx`, `gy`) at the header's resolution in the map frame the robots
//! share, and carry ages, not stamps, so two hosts' clocks never have to agree. The daemon
//! trusts nothing that arrives on `<prefix>/remote`: [`EvidenceCell::validate`] checks every
//! field it uses, and a rejected message or cell is counted by [`RemoteRejection`] reason.
//! `include/terraspec.h` declares both (`TerraspecEvidenceHeader`, `TerraspecEvidenceCell`)
//! for a process in another language that feeds `<prefix>/remote`; `tests/layout.rs` pins
//! their layout against it.

use iceoryx2::prelude::ZeroCopySend;

use crate::{CLASS_NAME_LEN, MAX_BANDS, MAX_CLASSES, MAX_CONDITIONS};

/// Bytes of a robot's name ([`EvidenceHeader::robot`]), NUL-padded UTF-8.
pub const ROBOT_NAME_LEN: usize = 32;

/// Room for rejection reasons in [`EvidenceHeader::remote_rejected`].
pub const MAX_REMOTE_REJECTIONS: usize = 16;

/// Most cells one evidence message carries; longer keyframes go out in parts.
pub const MAX_EVIDENCE_CELLS: usize = 4096;

/// [`EvidenceCell::observed_age_ms`] / [`EvidenceCell::measured_age_ms`] of a cell never
/// observed (measured).
pub const NEVER: u32 = u32::MAX;

crate::wire_enum! {
    /// What one evidence message is.
    pub enum EvidenceKind {
        /// Cells whose own evidence changed since the previous message.
        Update = 0 => "update",
        /// Every cell the robot holds own evidence for (in parts of at most
        /// [`MAX_EVIDENCE_CELLS`]; [`EvidenceHeader::part`] of [`EvidenceHeader::parts`]).
        Keyframe = 1 => "keyframe",
        /// On `<prefix>/remote` only: forget everything from [`EvidenceHeader::robot`] (it
        /// restarted in a new epoch, or left the fleet for good); no cells.
        Forget = 2 => "forget",
    }
}

crate::wire_enum! {
    /// Why the daemon refused a remote message or cell ([`EvidenceHeader::remote_rejected`]).
    pub enum RemoteRejection {
        /// The message's IPC version is not this daemon's.
        Version = 0 => "version",
        /// An unknown kind, an empty or invalid robot name, a cell count beyond the payload,
        /// a trust outside (0, 1].
        Header = 1 => "header",
        /// Its classes or conditions differ from this daemon's model (another model's
        /// probabilities cannot be fused).
        Model = 2 => "model",
        /// Its resolution differs from this map's.
        Resolution = 3 => "resolution",
        /// A cell with a non-finite, negative or out-of-range value.
        Cell = 4 => "cell",
        /// A cell outside this map's window (counted, not an error: the window moves).
        OutOfWindow = 5 => "out_of_window",
        /// A robot beyond `remote.max-robots`.
        Robots = 6 => "robots",
        /// A message of an epoch older than the robot's newest, or a sequence already
        /// taken in this epoch (re-sent).
        Stale = 7 => "stale",
    }
}

const _: () = assert!(RemoteRejection::COUNT <= MAX_REMOTE_REJECTIONS);

/// User header of `<prefix>/fleet/own` and `<prefix>/remote`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecEvidenceHeaderV3")]
pub struct EvidenceHeader {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// [`EvidenceKind`] wire value.
    pub kind: u32,
    /// The sending daemon run's epoch: its start time (the first
    /// [`crate::map::MapHeader::epoch`]; unlike the map's it does not move on at a window
    /// jump, whose words stay true). A newer one means the daemon restarted.
    pub epoch: u64,
    /// The sending daemon's map sequence of this message (strictly increasing within an
    /// epoch; the parts of one keyframe share it).
    pub sequence: u64,
    /// Own messages: the map's clock the cells' ages count from (ns); remote: 0.
    pub stamp_ns: u64,
    /// Cell side (m) of `gx`, `gy`.
    pub resolution: f32,
    /// Cells in the payload that are in use.
    pub cell_count: u32,
    /// Classes in use (≤ [`MAX_CLASSES`]).
    pub class_count: u32,
    /// Conditions in use (≤ [`MAX_CONDITIONS`]).
    pub condition_count: u32,
    /// Bands of each cell's [`EvidenceCell::spectrum`] in use (≤ [`MAX_BANDS`]; 0: the
    /// cells carry no spectrum).
    pub band_count: u32,
    /// Remote: how far the receiving fleet trusts the sender, in (0, 1] (its evidence
    /// counts this much of the sender's own weight); own: 1.
    pub trust: f32,
    /// This part of a keyframe, from 0 (0 for other kinds).
    pub part: u16,
    /// Parts of this keyframe (1 for other kinds).
    pub parts: u16,
    /// Remote: the sending robot's name; own: empty.
    pub robot: [u8; ROBOT_NAME_LEN],
    /// Class names, NUL-padded UTF-8.
    pub class_names: [[u8; CLASS_NAME_LEN]; MAX_CLASSES],
    /// Condition names, NUL-padded UTF-8.
    pub condition_names: [[u8; CLASS_NAME_LEN]; MAX_CONDITIONS],
    /// Own messages: remote messages the daemon took (valid or not).
    pub remote_received: u64,
    /// Own messages: remote cells it fused.
    pub remote_cells: u64,
    /// Own messages: remote messages or cells it refused, by [`RemoteRejection`] reason.
    pub remote_rejected: [u64; MAX_REMOTE_REJECTIONS],
}

impl Default for EvidenceHeader {
    fn default() -> Self {
        EvidenceHeader {
            version: crate::IPC_VERSION,
            kind: EvidenceKind::Update as u32,
            epoch: 0,
            sequence: 0,
            stamp_ns: 0,
            resolution: 0.0,
            cell_count: 0,
            class_count: 0,
            condition_count: 0,
            band_count: 0,
            trust: 1.0,
            part: 0,
            parts: 1,
            robot: [0; ROBOT_NAME_LEN],
            class_names: [[0; CLASS_NAME_LEN]; MAX_CLASSES],
            condition_names: [[0; CLASS_NAME_LEN]; MAX_CONDITIONS],
            remote_received: 0,
            remote_cells: 0,
            remote_rejected: [0; MAX_REMOTE_REJECTIONS],
        }
    }
}

impl EvidenceHeader {
    /// The sending robot's name ([`Self::robot`]).
    pub fn robot_name(&self) -> &str {
        crate::decode_name(&self.robot)
    }

    /// The message's kind, `None` for a value this contract does not define.
    pub fn kind(&self) -> Option<EvidenceKind> {
        EvidenceKind::from_wire(self.kind)
    }

    /// Remote messages or cells refused, over every reason.
    pub fn remote_rejected_total(&self) -> u64 {
        self.remote_rejected.iter().sum()
    }
}

/// One cell of a robot's own evidence, in a shared map frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecEvidenceCellV3")]
pub struct EvidenceCell {
    /// World cell column (`floor(x / resolution)`, map frame).
    pub gx: i32,
    /// World cell row (`floor(y / resolution)`).
    pub gy: i32,
    /// Class probabilities (sum 1 over the header's class count, or all 0 for a cell known
    /// only from wheel contacts).
    pub class_probs: [f32; MAX_CLASSES],
    /// Condition probabilities (sum 1 over the header's condition count, or all 0).
    pub condition_probs: [f32; MAX_CONDITIONS],
    /// The robot's own friction estimate for the cell.
    pub friction_mean: f32,
    /// Its standard deviation at the message's time.
    pub friction_std: f32,
    /// Class evidence behind `class_probs` (the sender's forgotten, quality-weighted count
    /// of views).
    pub evidence: f32,
    /// Evidence of measured (contact) friction, in unit-weight measurements (0: none).
    pub measured_evidence: f32,
    /// Age of the newest own view at the message's time (ms), [`NEVER`] if none.
    pub observed_age_ms: u32,
    /// Age of the newest own contact measurement (ms), [`NEVER`] if none.
    pub measured_age_ms: u32,
    /// Own views fused.
    pub observations: u32,
    /// Own contact measurements fused.
    pub measurements: u32,
    /// Argmax class, [`crate::map::NO_CLASS`] if none.
    pub class_id: u8,
    /// Argmax condition, [`crate::map::NO_CONDITION`] if none.
    pub condition_id: u8,
    /// The sender's [`crate::map::provenance`] bits for the cell (`REMOTE` never set: own
    /// evidence only).
    pub provenance: u8,
    /// The sender's [`crate::map::cell_flags`] (`NOVEL`, `SHIFTED`).
    pub flags: u8,
    /// The cell's fused reflectance spectrum, quantised ([`quantise_reflectance`]), over
    /// the header's `band_count` bands; zero past them.
    pub spectrum: [u8; MAX_BANDS],
}

impl Default for EvidenceCell {
    fn default() -> Self {
        EvidenceCell {
            gx: 0,
            gy: 0,
            class_probs: [0.0; MAX_CLASSES],
            condition_probs: [0.0; MAX_CONDITIONS],
            friction_mean: 0.0,
            friction_std: 0.0,
            evidence: 0.0,
            measured_evidence: 0.0,
            observed_age_ms: NEVER,
            measured_age_ms: NEVER,
            observations: 0,
            measurements: 0,
            class_id: crate::map::NO_CLASS,
            condition_id: crate::map::NO_CONDITION,
            provenance: 0,
            flags: 0,
            spectrum: [0; MAX_BANDS],
        }
    }
}

/// A reflectance in [0, 1] as one byte of [`EvidenceCell::spectrum`]: `round(r × 255)`,
/// clamped to [0, 1] first (NaN reads 0). The step, 1/255, is far below a fused spectrum's
/// own error.
pub fn quantise_reflectance(r: f32) -> u8 {
    (r.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// The reflectance a byte of [`EvidenceCell::spectrum`] stands for.
pub fn reflectance(q: u8) -> f32 {
    f32::from(q) / 255.0
}

/// Highest friction coefficient a remote cell may claim.
pub const MAX_FRICTION: f32 = 3.0;

impl EvidenceCell {
    /// True when every field the daemon uses is in range for a message of `classes` classes,
    /// `conditions` conditions and `bands` spectrum bands: finite probabilities in [0, 1]
    /// summing to 1 (± 1 %) or all zero, zero past the counts; friction in [0,
    /// [`MAX_FRICTION`]] with a finite, positive std; finite non-negative evidence; an
    /// observed or measured age; ids in range or their sentinels; no spectrum past `bands`.
    pub fn validate(&self, classes: usize, conditions: usize, bands: usize) -> bool {
        let probs_ok = |p: &[f32], n: usize| {
            let (used, rest) = p.split_at(n.min(p.len()));
            let sum: f32 = used.iter().sum();
            used.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v))
                && rest.iter().all(|v| *v == 0.0)
                && (sum == 0.0 || (sum - 1.0).abs() <= 0.01)
        };
        let id_ok = |id: u8, n: usize| id == u8::MAX || (id as usize) < n;
        probs_ok(&self.class_probs, classes)
            && probs_ok(&self.condition_probs, conditions)
            && self.friction_mean.is_finite()
            && (0.0..=MAX_FRICTION).contains(&self.friction_mean)
            && self.friction_std.is_finite()
            && self.friction_std > 0.0
            && self.evidence.is_finite()
            && self.evidence >= 0.0
            && self.measured_evidence.is_finite()
            && self.measured_evidence >= 0.0
            && (self.observed_age_ms != NEVER || self.measured_age_ms != NEVER)
            && id_ok(self.class_id, classes)
            && id_ok(self.condition_id, conditions)
            && self.spectrum.iter().skip(bands).all(|q| *q == 0)
    }

    /// True when the class probabilities hold anything (a cell seen by a camera).
    pub fn has_classes(&self) -> bool {
        self.class_probs.iter().any(|p| *p > 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen() -> EvidenceCell {
        let mut c = EvidenceCell {
            friction_mean: 0.6,
            friction_std: 0.1,
            evidence: 3.0,
            observed_age_ms: 10,
            ..Default::default()
        };
        c.class_probs[..2].copy_from_slice(&[0.25, 0.75]);
        c.condition_probs[..3].copy_from_slice(&[0.8, 0.1, 0.1]);
        (c.class_id, c.condition_id) = (1, 0);
        c
    }

    #[test]
    fn a_well_formed_cell_passes_and_each_broken_field_fails() {
        let mut spectral = seen();
        spectral.spectrum[..3].copy_from_slice(&[10, 200, 255]);
        assert!(spectral.validate(2, 3, 3));
        let broken: [fn(&mut EvidenceCell); 12] = [
            |c| c.class_probs[0] = f32::NAN,
            |c| c.class_probs[0] = 0.5,
            |c| c.class_probs[5] = 0.1,
            |c| c.condition_probs[1] = -0.1,
            |c| c.friction_mean = 7.0,
            |c| c.friction_std = 0.0,
            |c| c.friction_std = f32::INFINITY,
            |c| c.evidence = -1.0,
            |c| c.observed_age_ms = NEVER,
            |c| c.class_id = 2,
            |c| c.condition_id = 3,
            |c| c.spectrum[3] = 1,
        ];
        for (i, breaks) in broken.iter().enumerate() {
            let mut c = seen();
            breaks(&mut c);
            assert!(!c.validate(2, 3, 3), "broken field {i} passed");
        }
    }

    #[test]
    fn a_cell_known_only_from_contacts_has_no_classes_and_passes() {
        let c = EvidenceCell {
            friction_mean: 0.2,
            friction_std: 0.05,
            measured_evidence: 2.0,
            measured_age_ms: 5,
            ..Default::default()
        };
        assert!(c.validate(8, 3, 0));
        assert!(!c.has_classes());
    }

    #[test]
    fn a_reflectance_survives_quantising_to_half_a_step() {
        for r in [0.0f32, 0.001, 0.25, 0.5, 0.731, 1.0] {
            assert!((reflectance(quantise_reflectance(r)) - r).abs() <= 0.5 / 255.0 + 1e-7, "{r}");
        }
        assert_eq!(quantise_reflectance(-0.2), 0);
        assert_eq!(quantise_reflectance(1.4), 255);
        assert_eq!(quantise_reflectance(f32::NAN), 0);
    }
}
