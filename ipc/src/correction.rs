//! The daemon's online friction correction, published once a second on
//! `<prefix>/corrections`.
//!
//! Where the robot both saw a cell and drove over it, the daemon pairs the model's fused
//! friction with the friction the wheels measured. Per (class, condition) it fits
//! `measured ≈ offset + scale × model` and applies that to cells it has only seen
//! (`docs/perception.md`, section Contacts). This table is the fit, for operators
//! (`terraspec stats`) and planners that want to judge it, with a summary of the friction
//! learner that predicts friction by appearance ([`LearnerSummary`]).

use iceoryx2::prelude::ZeroCopySend;

use crate::{CLASS_NAME_LEN, MAX_CLASSES, MAX_CONDITIONS};

/// Entries of a [`CorrectionTable`]: one per (class, condition).
pub const MAX_CORRECTIONS: usize = MAX_CLASSES * MAX_CONDITIONS;
/// Contact sources (wheels, feet) the daemon tracks; `contact.max-sources` is at most this.
pub const MAX_CONTACT_SOURCES: usize = 16;

/// How one contact source (a wheel or foot) agrees with the map.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecContactSourceV3")]
pub struct SourceHealth {
    /// The writer's id of the source ([`crate::contact::ContactSample::source`]).
    pub source: u32,
    /// Samples fused from it.
    pub samples: u32,
    /// Factor its reported variances are inflated by: the running mean of its normalised
    /// squared innovations against the other sources over the median source's, at least 1
    /// (a wheel that claims a precision it does not have loses weight).
    pub variance_scale: f32,
    /// Its estimated bias against the other sources (friction units), subtracted from its
    /// samples.
    pub bias: f32,
}

/// What the daemon's friction learner holds (every field zero while it runs none: a model
/// without an embedding, or `learner.enabled = false`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecLearnerSummaryV3")]
pub struct LearnerSummary {
    /// 1 while the daemon runs a friction learner.
    pub enabled: u32,
    /// Pairs (driven-and-seen cells) it holds.
    pub pairs: u32,
    /// Pairs learned since start, forgotten ones included.
    pub learned: u64,
    /// The pairs' summed current weight (forgetting, robust weights, shifts applied).
    pub effective_pairs: f32,
    /// Mean |error| of its held-out predictions of the last pairs (each predicted before
    /// it was learned); NaN before any.
    pub holdout_mae: f32,
    /// Share of those within 2 predicted std; NaN before any.
    pub holdout_coverage_2sigma: f32,
    /// Factor on its predicted variances, from the held-out residuals.
    pub calibration: f32,
    /// Cells of the window with a learned friction (published where its variance is below
    /// the class-keyed correction's).
    pub cells_predicted: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// The fitted correction of one (class, condition).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecCorrectionV3")]
pub struct Correction {
    /// Added to the scaled model friction.
    pub offset: f32,
    /// Factor on the model friction.
    pub scale: f32,
    /// Std of what the corrected model friction still misses on a cell (the residual of the
    /// fit, with its parameter uncertainty at the class's typical friction).
    pub residual_std: f32,
    /// Driven-and-seen cells mostly of this (class, condition) behind the fit (forgotten, so
    /// fractional counts are possible; its cells count as corrected from
    /// [`CorrectionTable::min_cells`]).
    pub cells: f32,
}

/// Every (class, condition)'s correction, row-major: entry `class * condition_count +
/// condition` (condition 0 alone for a model without a condition head).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecCorrectionTableV3")]
pub struct CorrectionTable {
    /// [`crate::IPC_VERSION`].
    pub version: u32,
    /// Classes (rows).
    pub class_count: u32,
    /// Map epoch the table belongs to ([`crate::map::MapHeader::epoch`]).
    pub epoch: u64,
    /// Map stamp when the table was published (ns).
    pub stamp_ns: u64,
    /// Conditions per class (1 for a model without a condition head).
    pub condition_count: u32,
    /// Cells of its own a key needs before the cells of that key count as corrected
    /// (`contact.min-cells`; every key's fit is applied, in proportion to a cell's
    /// membership, whatever its cells).
    pub min_cells: f32,
    /// Contact samples fused into the map since start.
    pub contacts_fused: u64,
    /// Class names, as in the map header.
    pub class_names: [[u8; CLASS_NAME_LEN]; MAX_CLASSES],
    /// Condition names, as in the map header (empty for a model without a condition head).
    pub condition_names: [[u8; CLASS_NAME_LEN]; MAX_CONDITIONS],
    /// The fits.
    pub entries: [Correction; MAX_CORRECTIONS],
    /// Per contact source, in the order the daemon first heard them (unused entries zero).
    pub sources: [SourceHealth; MAX_CONTACT_SOURCES],
    /// The friction learner.
    pub learner: LearnerSummary,
}

impl Default for CorrectionTable {
    fn default() -> Self {
        CorrectionTable {
            version: crate::IPC_VERSION,
            class_count: 0,
            epoch: 0,
            stamp_ns: 0,
            condition_count: 1,
            min_cells: 0.0,
            contacts_fused: 0,
            class_names: [[0; CLASS_NAME_LEN]; MAX_CLASSES],
            condition_names: [[0; CLASS_NAME_LEN]; MAX_CONDITIONS],
            entries: [Correction::default(); MAX_CORRECTIONS],
            sources: [SourceHealth::default(); MAX_CONTACT_SOURCES],
            learner: LearnerSummary::default(),
        }
    }
}

impl CorrectionTable {
    /// The entry of (`class`, `condition`), if both are in range.
    pub fn entry(&self, class: usize, condition: usize) -> Option<&Correction> {
        let m = self.condition_count.max(1) as usize;
        if class >= self.class_count as usize || condition >= m {
            return None;
        }
        self.entries.get(class * m + condition)
    }
}
