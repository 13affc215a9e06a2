//! Answers cell lookups on `<prefix>/query` from the current map state.

use iceoryx2::port::server::Server;
use terraspec_ipc::query::{QueryKind, QueryRequest, QueryResponse, QueryStatus};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{self, Ipc, IpcNode, OpenError};
use terraspec_ipc::IPC_VERSION;

use crate::fusion::FusionParams;
use crate::terrain_map::TerrainMap;

/// Requests answered per cycle at most, so a flood of queries cannot starve the map.
const MAX_REQUESTS_PER_CYCLE: usize = 64;

/// The query server port.
pub struct QueryServer {
    server: Server<Ipc, QueryRequest, (), QueryResponse, ()>,
    _service: transport::QueryService,
}

impl QueryServer {
    /// Opens the query service.
    pub fn open(node: &IpcNode, names: &ServiceNames) -> Result<QueryServer, OpenError> {
        let service = transport::query(node, &names.query())?;
        let server = service.server_builder().create().map_err(|e| OpenError::new(&names.query(), e))?;
        Ok(QueryServer { server, _service: service })
    }

    /// Answers waiting requests; returns how many. A client that vanished mid-request is
    /// skipped without error.
    pub fn serve(&self, map: &TerrainMap, stale_after_ns: u64, params: &FusionParams) -> usize {
        let mut served = 0;
        while served < MAX_REQUESTS_PER_CYCLE {
            let Ok(Some(active)) = self.server.receive() else { break };
            let response = answer(active.payload(), map, stale_after_ns, params);
            if let Err(e) = active.send_copy(response) {
                tracing::debug!(error = ?e, "query client left before its answer");
            }
            served += 1;
        }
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
            let i = req.index as i64;
            let width = w.width() as i64;
            (req.index < w.len() as u32).then(|| (w.origin().0 + i % width, w.origin().1 + i / width))
        }
        (true, k) if k == QueryKind::Index as u32 || k == QueryKind::World as u32 => None,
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
        resp.index = w.index_of(cell).unwrap_or(0) as u32;
        (resp.centre_x, resp.centre_y) = w.cell_centre(cell);
    }
    resp
}
