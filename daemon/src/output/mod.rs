//! What leaves the daemon: the published map ([`publish`]), query answers
//! ([`query_server`]) and the map saved to disk ([`snapshot`]).

pub mod publish;
pub mod query_server;
pub mod snapshot;
