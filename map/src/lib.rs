//! terraspec-map: the terrain map's state and how predictions and wheel contacts change it,
//! a library with no I/O (the daemon's `patches/` schedules from it, `output/` publishes
//! it). Its modules stand in floors that import only downwards (`docs/architecture.md`,
//! "The map's floors"; `daemon/tests/module_structure.rs` checks them):
//!
//! 1. leaves: the model's error models ([`spectral_noise`], [`novelty`]), the rolling window
//!    ([`window`]), the contact layer's pair book and source statistics, the learner's
//!    features and posterior; a remote word on a cell and how it merges
//!    ([`remote::entry`]);
//! 2. [`cell`]: a cell's state, an observation, the fusion parameters; [`learner`]: friction
//!    learned online by appearance; [`remote`]: other robots' words on the window's cells;
//! 3. the filters ([`fusion`]), κ's running estimate ([`calibration`]), a cell's measured
//!    friction ([`contact::measured`]), the learner at work on the window ([`learned`]);
//! 4. the contact layer ([`contact`]);
//! 5. the condition estimator ([`condition`]; its evidence sources are a leaf);
//! 6. the planner-facing cell ([`planner_cell`]);
//! 7. the map itself ([`terrain_map`]).
//!
//! It depends on the IPC contract and the core types only, never on the daemon.

pub mod calibration;
pub mod cell;
pub mod condition;
pub mod contact;
pub mod fusion;
pub mod learned;
pub mod learner;
pub mod novelty;
pub mod planner_cell;
pub mod remote;
pub mod spectral_noise;
pub mod terrain_map;
#[cfg(test)]
mod test_rng;
#[cfg(test)]
mod test_sim;
pub mod window;
