//! A simulated model observing map cells, shared by the fusion and planner-cell tests.

use terraspec_core::config::raw::{RawContact, RawFusion};
use terraspec_ipc::map::Cell;

use crate::cell::{CellState, FuseOutcome, FusionParams, Observation};
use crate::contact::{ContactLayer, ContactParams};
use crate::fusion::fuse;
use crate::novelty::Novelty;
use crate::planner_cell::{to_cell, CellLayers};
use crate::spectral_noise::SpectralNoise;
use crate::test_rng::Rng;

/// Bands of a simulated spectrum.
pub const BANDS: usize = 61;
/// Classes of the simulated model.
pub const CLASSES: usize = 8;
/// Time between two views of a cell (ns).
pub const DT_NS: u64 = 100_000_000;
/// The simulated model's friction std.
pub const FRICTION_STD: f32 = 0.05;
/// The simulated model's std per band.
pub const SPECTRUM_STD: f32 = 0.02;
/// Two of the classes.
pub const ASPHALT: usize = 0;
pub const GRASS: usize = 3;

/// What the simulated model sees: class, friction and a brightness factor on the spectrum.
#[derive(Clone, Copy)]
pub struct Truth {
    pub class: usize,
    pub friction: f32,
    pub brightness: f32,
}

/// Dry asphalt.
pub const DRY: Truth = Truth { class: ASPHALT, friction: 0.70, brightness: 1.0 };

/// A contact layer that never heard a contact.
pub fn no_contacts() -> ContactLayer {
    ContactLayer::new(ContactParams::new(&RawContact::default()), CLASSES, 0)
}

/// A fused cell with its spectrum arrays.
pub struct Fused {
    pub state: CellState,
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
}

impl Fused {
    pub fn new() -> Fused {
        Fused { state: CellState::EMPTY, mean: vec![0.0; BANDS], var: vec![0.0; BANDS] }
    }

    pub fn cell(&self, now_ns: u64, params: &FusionParams) -> Cell {
        let mut cell = Cell::default();
        to_cell(
            &self.state,
            now_ns,
            u64::MAX,
            params,
            &CellLayers { contacts: &no_contacts(), learned: None, condition: None, remote: None },
            &mut cell,
        );
        cell
    }
}

/// A model observing one cell every 0.1 s at its measured noise level.
pub struct Sim {
    pub rng: Rng,
    pub protos: Vec<Vec<f32>>,
    pub novelty: Novelty,
    pub spectrum: Vec<f32>,
    pub probs: Vec<f32>,
    pub stamp_ns: u64,
    pub params: FusionParams,
    /// The spectral error covariance the fusion is told (None: bands independent).
    pub noise: Option<SpectralNoise>,
}

pub fn prototypes() -> Vec<Vec<f32>> {
    let shape = |c: usize, b: usize| {
        let x = b as f32 / (BANDS - 1) as f32;
        0.15 + 0.04 * c as f32 + 0.1 * (std::f32::consts::PI * x * (1.0 + 0.5 * c as f32)).sin()
    };
    (0..CLASSES).map(|c| (0..BANDS).map(|b| shape(c, b)).collect()).collect()
}

impl Sim {
    pub fn new(seed: u64) -> Sim {
        Sim {
            rng: Rng(seed),
            protos: prototypes(),
            novelty: Novelty::Prototypes(prototypes()),
            spectrum: vec![0.0; BANDS],
            probs: vec![0.0; CLASSES],
            stamp_ns: 1_000_000_000,
            params: defaults(),
            noise: None,
        }
    }

    pub fn draw_probs(&mut self, class: usize) {
        let p_true = (0.7 + 0.1 * self.rng.normal32()).clamp(0.3, 0.95);
        for p in &mut self.probs {
            *p = 0.1 + self.rng.uniform() as f32;
        }
        self.probs[class] = 0.0;
        let rest: f32 = self.probs.iter().sum();
        for p in &mut self.probs {
            *p *= (1.0 - p_true) / rest;
        }
        self.probs[class] = p_true;
    }

    pub fn step(&mut self, cell: &mut Fused, truth: Truth) -> FuseOutcome {
        self.step_at(cell, truth, 1.0)
    }

    /// One observation of `truth` at patch quality `quality`.
    pub fn step_at(&mut self, cell: &mut Fused, truth: Truth, quality: f32) -> FuseOutcome {
        self.stamp_ns += DT_NS;
        for (s, p) in self.spectrum.iter_mut().zip(&self.protos[truth.class]) {
            *s = p * truth.brightness + SPECTRUM_STD * self.rng.normal32();
        }
        self.draw_probs(truth.class);
        let obs = Observation {
            stamp_ns: self.stamp_ns,
            quality,
            spectrum: &self.spectrum,
            class_probs: &self.probs,
            condition_probs: &[],
            friction_mean: truth.friction + FRICTION_STD * self.rng.normal32(),
            friction_log_var: (FRICTION_STD * FRICTION_STD).ln(),
            embedding: &[],
        };
        fuse(&mut cell.state, &mut cell.mean, &mut cell.var, &obs, &self.params, &self.novelty, self.noise.as_ref())
    }

    /// Runs `n` observations of `truth`; returns the 1-based index of the first shift.
    pub fn run(&mut self, cell: &mut Fused, truth: Truth, n: usize) -> Option<usize> {
        let mut first = None;
        for i in 1..=n {
            if self.step(cell, truth).shifted {
                first = first.or(Some(i));
            }
        }
        first
    }
}

/// A quality-1 observation of the simulator's current spectrum and probabilities.
pub fn observation(sim: &Sim, stamp_ns: u64) -> Observation<'_> {
    Observation {
        stamp_ns,
        quality: 1.0,
        spectrum: &sim.spectrum,
        class_probs: &sim.probs,
        condition_probs: &[],
        friction_mean: 0.5,
        friction_log_var: -6.0,
        embedding: &[],
    }
}

pub fn defaults() -> FusionParams {
    FusionParams::from(&RawFusion::default())
}

/// Defaults with the change detector switched off, to measure the filters alone.
pub fn without_detector() -> FusionParams {
    FusionParams { cusum_threshold: f32::INFINITY, ..defaults() }
}
