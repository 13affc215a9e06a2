//! What leaves the daemon: the map's message stream and its sinks ([`outputs`], [`sink`]):
//! zero-copy to planners ([`iceoryx2_sink`]), the own evidence to the fleet process
//! ([`evidence_sink`]) and to disk ([`snapshot_sink`], in the
//! [`snapshot`] format), slow sinks on their own thread ([`detached`]); and query answers
//! ([`query_server`]).

pub mod detached;
pub mod evidence_sink;
pub mod iceoryx2_sink;
pub mod outputs;
pub mod query_server;
pub mod sink;
pub mod snapshot;
pub mod snapshot_sink;
