//! From a frame to the model's input: which cells it sees ([`projection`]), which of them
//! get the model's time and how many ([`schedule`], [`budget`]), and each cell's patch
//! warped into the batch tensor ([`patch`], [`half_scale`]).

pub mod budget;
pub mod half_scale;
pub mod patch;
pub mod projection;
pub mod schedule;
