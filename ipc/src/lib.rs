//! # terraspec-ipc: the shared-memory contract between `terraspecd` and its planners
//!
//! Everything here is plain data: `#[repr(C)]`, fixed-size arrays, no pointers, so a Rust,
//! C or C++ planner reads the same bytes (`include/terraspec.h` declares the same layout and a
//! test compiles a C program against it). Every type carries an explicit iceoryx2 type name
//! ending in `V3` (the contract's version, [`IPC_VERSION`]): a layout change must bump it, so an
//! old planner fails with `IncompatibleTypes` instead of reading garbage. What changed from
//! version 2, for planners, is in [Upgrading from IPC version 2 to 3](#upgrading-from-ipc-version-2-to-3).
//!
//! One module per direction:
//! - [`frame`]: camera frames and base poses, into the daemon;
//! - [`contact`]: friction measured at wheel or foot contacts, into the daemon;
//! - [`map`]: the published map (keyframes), its spectra and per-cycle updates, out to planners;
//! - [`replica`]: a planner's copy of the map, kept current from keyframes and updates;
//! - [`ports`]: typed ports for a camera (frames and their event) and a planner (the map into a replica);
//! - [`publisher`]: who sent a map message (a reader applies only terraspecd's);
//! - [`query`]: request-response lookups of one cell;
//! - [`stats`]: the daemon's counters and latencies;
//! - [`correction`]: the daemon's online friction correction learned from contacts;
//! - [`truth`]: ground truth published by the synthetic camera, for scoring.
//!
//! ## Services (all below a prefix, default `terraspec`; see [`services::ServiceNames`])
//! | service | pattern | user header | payload |
//! | --- | --- | --- | --- |
//! | `<p>/camera/<name>/frames` | pub/sub + event | [`frame::FrameHeader`] | `[u8]` pixels |
//! | `<p>/pose` | pub/sub | — | [`frame::PoseStamped`] |
//! | `<p>/contact` | pub/sub | — | [`contact::ContactSample`] |
//! | `<p>/map` | pub/sub (history 1) + event | [`map::MapHeader`] | `[`[`map::Cell`]`]` |
//! | `<p>/map/spectra` | pub/sub (history 1) | [`map::SpectraHeader`] | `[f32]`, band-major per cell |
//! | `<p>/map/updates` | pub/sub | [`map::MapHeader`] | `[`[`map::CellUpdate`]`]` |
//! | `<p>/query` | request-response | — | [`query::QueryRequest`] → [`query::QueryResponse`] |
//! | `<p>/stats` | pub/sub (history 1) | — | [`stats::StatsSample`] |
//! | `<p>/corrections` | pub/sub (history 1) | — | [`correction::CorrectionTable`] |
//! | `<p>/truth` | pub/sub (history 1) | [`truth::TruthHeader`] | `[`[`truth::TruthCell`]`]` |
//!
//! ## `Cell` byte layout (152 bytes, align 8)
//! | offset | field | type |
//! | --- | --- | --- |
//! | 0 | `class_probs` | `f32[16]` |
//! | 64 | `condition_probs` | `f32[4]` |
//! | 80 | `friction_mean` | `f32` |
//! | 84 | `friction_std` | `f32` |
//! | 88 | `confidence` | `f32` |
//! | 92 | `novelty` | `f32` |
//! | 96 | `evidence` | `f32` |
//! | 100 | `measured_evidence` | `f32` |
//! | 104 | `last_observed_ns` | `u64` |
//! | 112 | `last_shift_ns` | `u64` |
//! | 120 | `last_measured_ns` | `u64` |
//! | 128 | `condition_since_ns` | `u64` |
//! | 136 | `observations` | `u32` |
//! | 140 | `measurements` | `u32` |
//! | 144 | `class_id` | `u8` (255 = none) |
//! | 145 | `condition_id` | `u8` (255 = none) |
//! | 146 | `flags` | `u8` ([`map::cell_flags`]) |
//! | 147 | `provenance` | `u8` ([`map::provenance`]) |
//! | 148 | `condition_evidence` | `u8` ([`map::condition_evidence`]) |
//! | 149 | `reserved` | `u8[3]` |
//!
//! ## Upgrading from IPC version 2 to 3
//! Version 3 makes room, once, for what the next issues publish. Every new field is zero
//! (or a bit that is never set) until the issue named beside it fills it, except the two
//! the daemon can fill already (the `HEAD` condition-evidence bit and the provider
//! candidates), so a planner that ignores them sees the map it saw on version 2.
//!
//! - **A v2 planner fails to open, it does not misread.** Every type name ends in `V3` now
//!   (`TerraspecCellV3`, `TerraspecMapHeaderV3`, `TerraspecStatsV3`, …) and every header
//!   carries `version = 3`, so a v2 planner's open fails with `IncompatibleTypes`, and a
//!   v2 message that still reaches a v3 reader is refused by its version. Rebuild against
//!   the new `terraspec.h` (and `libterraspec_capi.so.3`) or update a Python mirror.
//! - **What moved.** [`map::Cell`] grew from 144 to 152 bytes: `condition_since_ns` is new
//!   at 128, so `observations` moved 128 → 136, `measurements` 132 → 140, `class_id` 136 →
//!   144, `condition_id` 137 → 145, `flags` 138 → 146, `provenance` 139 → 147; `reserved`
//!   shrank to 3 bytes at 149. [`map::CellUpdate`] (408 → 416 bytes) and
//!   [`query::QueryResponse`] (696 → 704) hold a cell, so their spectra moved by 8 bytes.
//!   [`stats::StatsSample`] grew from 576 to 960 bytes: `pose_rejected` and
//!   `contact_rejected` have room for 16 reasons each (was 8), which moves every field
//!   after `pose_rejected`; `reserved_budget` became `candidate_count` (same offset), and
//!   `candidates` is appended after `stages`. [`contact::ContactSample`] grew from 56 to
//!   64 bytes: `sequence` (u32) and `reserved` (u32) are appended. No other type changed
//!   its layout.
//! - **Numbered writers.** [`frame::PoseStamped`]'s `reserved` word is now `sequence`, and
//!   [`contact::ContactSample`] has one: the writer's count of messages sent, from 1;
//!   [`ports::Writer`] and the C ABI's contact publisher fill it in. A writer of its own
//!   may leave it 0 (not numbered); if it numbers, a gap is counted as messages lost.
//! - **New in the cell.** `condition_since_ns`: the stamp since which the current
//!   `condition_id` has held, 0 if unknown (the daemon's condition estimator, issue 28,
//!   fills it; `last_shift_ns` is a friction or spectral shift, not a condition change).
//!   `condition_evidence`: which evidence decided the condition, [`map::condition_evidence`]
//!   bits: `HEAD` (the model's condition head), `CHANGE` (the cell's own change of
//!   brightness), `NEIGHBOURS` (its observed neighbours) and `WHEELS` (measured friction
//!   against the cell's dry friction), set by the estimator; `HEAD` alone while it is off.
//!   Two [`map::provenance`] bits: `LEARNED` (friction learned
//!   online from the wheels by an appearance→friction regressor, issue 27) and `REMOTE`
//!   (evidence received from another robot, issue 29), never set until then.
//! - **New rejection reasons** (the hardening issue, 24): poses `speed`, `acceleration`,
//!   `angular_rate`, `stale`, `overwritten` (`out_of_window` is reserved and stays zero)
//!   ([`frame::PoseRejection`]); frames `motion` ([`frame::FrameRejection`]); contacts
//!   `speed`, `stale`, `out_of_window`, `overwritten` ([`contact::ContactRejection`]).
//! - **New in the stats.** `candidates` / `candidate_count`: what the provider check
//!   measured for each execution provider it tried ([`stats::ProviderCandidate`]: provider,
//!   precision, [`stats::CandidateOutcome`], time per patch, spectrum MSE and class agreement
//!   against the CPU EP), filled by the daemon now; empty when no provider besides the CPU
//!   EP was a candidate, so no check ran (issue 25 adds candidates). [`stats::InferenceProvider::OpenVinoDirect`] (5, the
//!   OpenVINO runtime driven directly) is reported once issue 25 adds it.
#![warn(missing_docs)]

pub mod contact;
pub mod correction;
pub mod evidence;
pub mod feed;
pub mod frame;
pub mod map;
pub mod ports;
pub mod publisher;
pub mod query;
pub mod replica;
pub mod services;
pub mod stats;
pub mod transport;
pub mod truth;
mod wire_enum;

/// Version of this contract, written into every header.
///
/// History:
/// - 1: first release (frames, poses, map, spectra, updates, query, stats, truth).
/// - 2: map protocol v2, every type of round 2 in one change: camera metadata in frame
///   headers, cells with condition probabilities, evidence and provenance, epochs, message
///   kinds and cell order in map headers, spectra in updates, contact samples, stats with
///   every rejection reason and the inference provider.
/// - 3: room for the issues after 23, once: a cell's `condition_since_ns` and
///   `condition_evidence` bits, provenance `LEARNED` and `REMOTE`, six pose and four contact
///   rejection reasons (room for 16 each), the provider check's per-candidate results in
///   the stats, and the `openvino_direct` provider (see [the upgrade note](crate#upgrading-from-ipc-version-2-to-3)).
pub const IPC_VERSION: u32 = 3;

/// Most surface conditions a map can carry (capacity of [`map::Cell::condition_probs`]).
pub const MAX_CONDITIONS: usize = 4;

/// Most material classes a map can carry (capacity of [`map::Cell::class_probs`]).
pub const MAX_CLASSES: usize = 16;

/// Most spectral bands a model may predict (capacity of the fixed spectrum arrays).
pub const MAX_BANDS: usize = 64;

/// Bytes for one class name, NUL-padded UTF-8.
pub const CLASS_NAME_LEN: usize = 24;

/// The host's wall clock in ns since the Unix epoch: the clock every stamp on the wire
/// uses (frames, poses, contacts, maps). 0 if the clock reads before 1970.
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Encodes `name` into a fixed NUL-padded buffer, truncating at a char boundary.
pub fn encode_name<const N: usize>(name: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = name.len().min(N.saturating_sub(1));
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&name.as_bytes()[..end]);
    out
}

/// Decodes a NUL-padded name written by [`encode_name`]; invalid UTF-8 becomes `"?"`.
pub fn decode_name(bytes: &[u8]) -> &str {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    std::str::from_utf8(&bytes[..end]).unwrap_or("?")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_truncate_at_char_boundary() {
        let enc: [u8; 8] = encode_name("asphalt");
        assert_eq!(decode_name(&enc), "asphalt");
        let long: [u8; 4] = encode_name("äää");
        assert_eq!(decode_name(&long), "ä");
    }
}
