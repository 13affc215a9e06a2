//! Answers cell lookups on `<prefix>/query` from the current map state.

use terraspec_ipc::ports::{Query, QueryServerPort};
use terraspec_ipc::query::{QueryKind, QueryRequest, QueryResponse, QueryStatus};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{IpcNode, OpenError};
use terraspec_ipc::IPC_VERSION;

use terraspec_map::cell::FusionParams;
use terraspec_map::terrain_map::TerrainMap;

/// What the query server has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct QueryCounters {
    /// Requests answered.
    pub served: u64,
    /// Requests answered with `BadRequest`.
    pub bad: u64,
    /// Receive calls that failed.
    pub receive_errors: u64,
    /// Cycles that stopped at the cap with requests possibly waiting.
    pub capped: u64,
}

/// The query server port.
pub struct QueryServer {
    server: Query<QueryServerPort>,
    max_per_cycle: usize,
    /// What the server has seen.
    pub counters: QueryCounters,
}

impl QueryServer {
    /// Opens the query service.
    /// Opens the query service and takes its only server slot; answers at most
    /// `max_per_cycle` requests per [`Self::serve`].
    pub fn open(node: &IpcNode, names: &ServiceNames, max_per_cycle: usize) -> Result<QueryServer, OpenError> {
        let server = Query::server(node, names)?;
        Ok(QueryServer { server, max_per_cycle, counters: QueryCounters::default() })
    }

    /// Answers waiting requests, at most the per-cycle cap; returns how many. A client
    /// that vanished mid-request is skipped without error.
    pub fn serve(&mut self, map: &TerrainMap, stale_after_ns: u64, params: &FusionParams) -> usize {
        let mut served = 0;
        while served < self.max_per_cycle {
            let active = match self.server.port().receive() {
                Ok(Some(active)) => active,
                Ok(None) => return served,
                Err(e) => {
                    self.counters.receive_errors += 1;
                    tracing::debug!(error = ?e, "query receive failed");
                    return served;
                }
            };
            let response = answer(active.payload(), map, stale_after_ns, params);
            self.counters.bad += u64::from(response.status == QueryStatus::BadRequest as u32);
            if let Err(e) = active.send_copy(response) {
                tracing::debug!(error = ?e, "query client left before its answer");
            }
            served += 1;
            self.counters.served += 1;
        }
        self.counters.capped += 1;
        served
    }
}

/// The response to one request.
pub fn answer(req: &QueryRequest, map: &TerrainMap, stale_after_ns: u64, params: &FusionParams) -> QueryResponse {
    let mut resp = QueryResponse { map_sequence: map.sequence, ..QueryResponse::default() };
    let w = map.window();
    let cell = match (req.version == IPC_VERSION, req.kind) {
        (true, k) if k == QueryKind::World as u32 && req.x.is_finite() && req.y.is_finite() => {
            Some(w.world_cell(req.x, req.y))
        }
        (true, k) if k == QueryKind::Index as u32 => {
            (req.index < w.len() as u32).then(|| w.world_of_slot(req.index as usize))
        }
        (true, k) if k == QueryKind::Index as u32 => None,
        // A NaN or infinite coordinate is a malformed request, not a point off the map.
        _ => return resp,
    };
    let Some(cell) = cell.filter(|c| w.contains(*c)) else {
        resp.status = QueryStatus::OutsideMap as u32;
        return resp;
    };
    if let Some(found) = map.lookup(cell, stale_after_ns, params, &mut resp.spectrum, &mut resp.spectrum_std) {
        resp.cell = found;
        resp.status = QueryStatus::Ok as u32;
        resp.band_count = map.bands() as u32;
        resp.index = w.slot(cell).unwrap_or(0) as u32;
        (resp.centre_x, resp.centre_y) = w.cell_centre(cell);
    }
    resp
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_core::config::raw::{RawFusion, RawMap};

    fn ask(map: &TerrainMap, x: f64, y: f64) -> u32 {
        let req = QueryRequest { version: IPC_VERSION, kind: QueryKind::World as u32, x, y, ..QueryRequest::default() };
        answer(&req, map, 1, &FusionParams::from(&RawFusion::default())).status
    }

    #[test]
    fn non_finite_points_are_bad_requests_and_far_points_are_outside() {
        let map = TerrainMap::new(&RawMap::default(), 4);
        assert_eq!(ask(&map, f64::NAN, 0.0), QueryStatus::BadRequest as u32);
        assert_eq!(ask(&map, 0.0, f64::INFINITY), QueryStatus::BadRequest as u32);
        assert_eq!(ask(&map, 1e300, -1e300), QueryStatus::OutsideMap as u32);
        assert_eq!(ask(&map, -1e19, 0.0), QueryStatus::OutsideMap as u32);
    }
}
