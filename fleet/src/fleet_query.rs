//! `terraspec-fleet query X Y` (and `terraspec query --fleet X Y`, which runs it): asks every
//! robot of the fleet for its cell at a map point and prints the answers merged, with the
//! robots that are present (their liveliness token is up) but did not answer within the
//! timeout marked, so a partial answer is never mistaken for the fleet's.

use std::collections::BTreeSet;
use std::time::Duration;

use serde::Serialize;
use zenoh::handlers::FifoChannel;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Wait;

use crate::bridge::{zenoh_config, CellAnswer};
use crate::config::FleetConfig;

/// The merged answer.
#[derive(Debug, Serialize)]
pub struct FleetAnswer {
    /// The point asked (m, map frame).
    pub x: f64,
    /// See `x`.
    pub y: f64,
    /// Each robot's answer, by robot name.
    pub answers: Vec<CellAnswer>,
    /// Robots present in the fleet that did not answer in time.
    pub missing: Vec<String>,
    /// Robots that answered with an error, and the error.
    pub errors: Vec<String>,
    /// True when some present robot did not answer, or answered with an error.
    pub partial: bool,
}

/// Asks the fleet of `config` for its cells at (`x`, `y`), waiting up to `timeout`.
pub fn ask(config: &FleetConfig, x: f64, y: f64, timeout: Duration) -> anyhow::Result<FleetAnswer> {
    // A client of the fleet, not a member: it listens nowhere and reaches the robots through
    // the endpoints this robot listens on and connects to.
    let mut c = config.clone();
    c.zenoh.connect.extend(c.zenoh.listen.drain(..).map(|e| e.replace("0.0.0.0", "127.0.0.1")));
    let session = zenoh::open(zenoh_config(&c)?).wait().map_err(|e| anyhow::anyhow!("opening the session: {e}"))?;
    let fleet = &config.fleet.name;
    let alive = session
        .liveliness()
        .get(format!("terraspec/{fleet}/*/alive"))
        .timeout(timeout)
        .wait()
        .map_err(|e| anyhow::anyhow!("asking who is present: {e}"))?;
    // Every robot's queryable, not the nearest one (Zenoh's default target).
    let replies = session
        .get(format!("terraspec/{fleet}/*/cell?x={x};y={y}"))
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout)
        .with(FifoChannel::new(256))
        .wait()
        .map_err(|e| anyhow::anyhow!("asking the cells: {e}"))?;
    let mut present = BTreeSet::new();
    while let Ok(reply) = alive.recv() {
        if let Ok(sample) = reply.result() {
            if let Some(robot) = sample.key_expr().as_str().split('/').nth(2) {
                present.insert(robot.to_string());
            }
        }
    }
    let (mut answers, mut errors) = (Vec::new(), Vec::new());
    while let Ok(reply) = replies.recv() {
        match reply.result() {
            Ok(sample) => match serde_json::from_slice::<CellAnswer>(&sample.payload().to_bytes()) {
                Ok(answer) => answers.push(answer),
                Err(e) => errors.push(format!("{}: not an answer ({e})", sample.key_expr())),
            },
            Err(e) => errors.push(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
        }
    }
    answers.sort_by(|a, b| a.robot.cmp(&b.robot));
    let answered: BTreeSet<&str> = answers.iter().map(|a| a.robot.as_str()).collect();
    let missing: Vec<String> = present.iter().filter(|r| !answered.contains(r.as_str())).cloned().collect();
    let partial = !missing.is_empty() || !errors.is_empty();
    Ok(FleetAnswer { x, y, answers, missing, errors, partial })
}
