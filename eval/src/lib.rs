//! terraspec-eval: what a planner-side program needs to judge a map, shared by the CLI
//! (`terraspec demo`, `stats`), the end-to-end tests and the benches.
//!
//! - [`map_copy`]: owned copies of the published map, its spectra and the synthetic
//!   camera's ground truth;
//! - [`score`]: the map against the truth (class, condition and friction accuracy, the
//!   no-fusion baseline, novelty);
//! - [`calibration`]: whether its fused probabilities can be trusted (ECE).

pub mod calibration;
pub mod map_copy;
pub mod score;

pub use map_copy::{MapCopy, Spectra, TruthGrid};
pub use score::{
    score_conditions, score_friction, score_latest_views, score_map, score_novelty, BaselineScore, ConditionScore,
    FrictionScore, NoveltyScore, Score, TRUTH_CONDITIONS,
};
