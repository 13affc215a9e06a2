//! The map's state and how predictions change it: per-cell fusion ([`fusion`]) with its
//! error models ([`calibration`], [`spectral_noise`], [`novelty`]), wheel contacts
//! ([`contact`]), and the rolling window the cells live in ([`window`], [`terrain_map`]).

pub mod calibration;
pub mod contact;
pub mod fusion;
pub mod novelty;
pub mod spectral_noise;
pub mod terrain_map;
pub mod window;
