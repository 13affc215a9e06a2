//! Contact intake: takes samples from `<prefix>/contact`, judges every field once, and
//! turns the ones it keeps into friction measurements.
//!
//! Like frames, nothing another process wrote is trusted: [`ContactSample::validate`]
//! checks values and ranges, and this module adds what needs state: stamps must rise per
//! source (an older one is `stamp`, or `stale` beyond `intake.pose-max-gap-ms`) and may not
//! lead the host clock; a source's contact point may not move faster than
//! `intake.max-speed-mps` plus `intake.pose-noise-m` since its last accepted sample (so one
//! sample far away is refused, and a relocalised map is followed once the time since
//! allows the jump); each source has a token bucket of `contact.max-rate-hz` (host time),
//! and only `contact.max-sources` distinct ids get state, so a flood of samples or of
//! source ids costs a counter, not memory or time. Samples a writer numbered but the
//! daemon never read (overwritten in the receive buffer) are counted as `overwritten`.

use terraspec_ipc::contact::{contact_flags, ContactRejection, ContactSample};
use terraspec_ipc::ports::Reader;
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::MAX_CONTACT_REJECTIONS;
use terraspec_ipc::transport::{IpcNode, OpenError};

use terraspec_core::config::raw::RawContact;
use terraspec_core::config::sections::IntakeLimits;

use crate::intake::sequence_gaps::SequenceGaps;
use crate::intake::slip::SlipModel;
use terraspec_map::contact::ContactMeasurement;

/// A bucket holds this many seconds of a source's rate: a controller may send a burst.
const BURST_S: f64 = 0.25;
/// A bucket holds at least this many samples.
const MIN_BURST: f64 = 8.0;

/// What contact intake saw; `received = accepted + Σ rejected`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ContactCounters {
    /// Samples taken from the service.
    pub received: u64,
    /// Samples rejected, by [`ContactRejection`].
    pub rejected: [u64; MAX_CONTACT_REJECTIONS],
    /// Receive calls that failed.
    pub receive_errors: u64,
    /// Cycles that stopped at `contact.max-per-cycle`.
    pub receive_capped: u64,
}

/// Limits contact intake applies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactLimits {
    /// Largest |x| or |y| of a contact point (m), `intake.max-pose-abs-m`.
    pub max_abs_m: f64,
    /// Largest lead of a stamp over the host clock (ns), `intake.max-stamp-lead-ms`.
    pub max_stamp_lead_ns: u64,
    /// An out-of-order sample older than its source's newest by more is stale (ns),
    /// `intake.pose-max-gap-ms`.
    pub stale_ns: u64,
    /// Fastest a contact point may move (m/s), `intake.max-speed-mps`.
    pub max_speed_mps: f64,
    /// Position noise allowed on top (m), `intake.pose-noise-m`.
    pub noise_m: f64,
    /// Samples per second per source.
    pub max_rate_hz: f64,
    /// Distinct sources.
    pub max_sources: usize,
    /// Samples per cycle.
    pub max_per_cycle: usize,
    /// Slip-to-friction conversion.
    pub slip: SlipModel,
}

impl ContactLimits {
    /// The limits of `contact` and the shared intake bounds.
    pub fn new(contact: &RawContact, intake: &IntakeLimits) -> ContactLimits {
        ContactLimits {
            max_abs_m: intake.frame.max_pose_abs_m,
            max_stamp_lead_ns: intake.max_stamp_lead_ns,
            stale_ns: intake.pose_max_gap_ns,
            max_speed_mps: intake.motion.max_speed_mps,
            noise_m: intake.motion.noise_m,
            max_rate_hz: contact.max_rate_hz,
            max_sources: contact.max_sources as usize,
            max_per_cycle: contact.max_per_cycle,
            slip: SlipModel::from(contact),
        }
    }
}

/// Per-source intake state.
#[derive(Debug, Clone, Copy)]
struct SourceState {
    id: u32,
    last_stamp_ns: u64,
    /// Where its last accepted sample touched the ground.
    last_xy: (f64, f64),
    tokens: f64,
    refilled_ns: u64,
}

/// The contact subscription and its per-source state.
pub struct ContactIntake {
    subscriber: Reader<ContactSample>,
    limits: ContactLimits,
    sources: Vec<SourceState>,
    gaps: SequenceGaps,
    /// What intake has seen.
    pub counters: ContactCounters,
}

impl ContactIntake {
    /// Subscribes to `<prefix>/contact`.
    pub fn open(node: &IpcNode, names: &ServiceNames, limits: ContactLimits) -> Result<ContactIntake, OpenError> {
        Ok(ContactIntake {
            subscriber: Reader::open(node, names)?,
            limits,
            sources: Vec::with_capacity(limits.max_sources),
            gaps: SequenceGaps::default(),
            counters: ContactCounters::default(),
        })
    }

    /// Takes waiting samples (at most the per-cycle cap) and appends the accepted ones to
    /// `out`, oldest first; `now_ns` is the host clock.
    pub fn drain(&mut self, now_ns: u64, out: &mut Vec<ContactMeasurement>) {
        for _ in 0..self.limits.max_per_cycle {
            match self.subscriber.receive_from() {
                Ok(Some((message, writer))) => {
                    self.counters.received += 1;
                    let lost = self.gaps.lost(writer, message.sequence);
                    self.counters.rejected[ContactRejection::Overwritten as usize] += lost;
                    match judge(&mut self.sources, &self.limits, &message, now_ns) {
                        Ok(m) => out.push(m),
                        Err(reason) => self.counters.rejected[reason as usize] += 1,
                    }
                }
                Ok(None) => return,
                Err(e) => {
                    self.counters.receive_errors += 1;
                    tracing::debug!(error = ?e, "contact receive failed");
                    return;
                }
            }
        }
        self.counters.receive_capped += 1;
    }
}

impl ContactIntake {
    /// The writers' ids of the sources heard so far, by dense index.
    pub fn source_ids(&self) -> impl Iterator<Item = u32> + '_ {
        self.sources.iter().map(|s| s.id)
    }
}

/// Validates one sample against the limits and its source's state; converts slip samples.
fn judge(
    sources: &mut Vec<SourceState>,
    limits: &ContactLimits,
    message: &ContactSample,
    now_ns: u64,
) -> Result<ContactMeasurement, ContactRejection> {
    message.validate(limits.max_abs_m)?;
    if message.stamp_ns > now_ns.saturating_add(limits.max_stamp_lead_ns) {
        return Err(ContactRejection::FutureStamp);
    }
    let index = match sources.iter().position(|s| s.id == message.source) {
        Some(i) => i,
        None if sources.len() < limits.max_sources => {
            let burst = (limits.max_rate_hz * BURST_S).max(MIN_BURST);
            let state = SourceState {
                id: message.source,
                last_stamp_ns: 0,
                last_xy: (message.x, message.y),
                tokens: burst,
                refilled_ns: now_ns,
            };
            sources.push(state);
            sources.len() - 1
        }
        None => return Err(ContactRejection::Rate),
    };
    let source = &mut sources[index];
    if message.stamp_ns <= source.last_stamp_ns {
        let stale = source.last_stamp_ns - message.stamp_ns > limits.stale_ns;
        return Err(if stale { ContactRejection::Stale } else { ContactRejection::Stamp });
    }
    if source.last_stamp_ns > 0 {
        let dt_s = (message.stamp_ns - source.last_stamp_ns) as f64 * 1e-9;
        let moved = (message.x - source.last_xy.0).hypot(message.y - source.last_xy.1);
        if moved > limits.noise_m + limits.max_speed_mps * dt_s {
            return Err(ContactRejection::Speed);
        }
    }
    let burst = (limits.max_rate_hz * BURST_S).max(MIN_BURST);
    let elapsed_s = now_ns.saturating_sub(source.refilled_ns) as f64 * 1e-9;
    source.tokens = (source.tokens + elapsed_s * limits.max_rate_hz).min(burst);
    source.refilled_ns = now_ns;
    if source.tokens < 1.0 {
        return Err(ContactRejection::Rate);
    }
    let (friction, variance) = if message.flags & contact_flags::FRICTION != 0 {
        (message.friction, message.friction_var)
    } else {
        limits.slip.friction(message.slip_ratio, message.normal_load_n, message.traction_force_n)?
    };
    source.tokens -= 1.0;
    source.last_stamp_ns = message.stamp_ns;
    source.last_xy = (message.x, message.y);
    Ok(ContactMeasurement {
        source: index as u32,
        stamp_ns: message.stamp_ns,
        x: message.x,
        y: message.y,
        friction,
        variance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 1_000_000_000_000;

    fn limits() -> ContactLimits {
        let intake = terraspec_core::config::Config::default_config().intake;
        ContactLimits { max_abs_m: 1e4, ..ContactLimits::new(&RawContact::default(), &intake) }
    }

    fn sample(source: u32, stamp_ns: u64) -> ContactSample {
        ContactSample {
            version: terraspec_ipc::IPC_VERSION,
            source,
            stamp_ns,
            x: 1.0,
            y: 2.0,
            friction: 0.6,
            friction_var: 4e-4,
            flags: contact_flags::FRICTION,
            ..Default::default()
        }
    }

    #[test]
    fn stamps_rise_per_source_and_may_not_lead_the_clock() {
        let (mut sources, l) = (Vec::new(), limits());
        assert!(judge(&mut sources, &l, &sample(3, NOW - 10), NOW).is_ok());
        assert_eq!(judge(&mut sources, &l, &sample(3, NOW - 10), NOW), Err(ContactRejection::Stamp));
        // Another source has its own order.
        assert!(judge(&mut sources, &l, &sample(4, NOW - 20), NOW).is_ok());
        assert_eq!(judge(&mut sources, &l, &sample(4, NOW + 2_000_000_000), NOW), Err(ContactRejection::FutureStamp));
    }

    #[test]
    fn a_contact_point_that_jumps_is_refused_until_the_time_since_allows_the_jump() {
        let (mut sources, l) = (Vec::new(), limits());
        assert!(judge(&mut sources, &l, &sample(0, NOW - 2_000_000_000), NOW).is_ok());
        let far = |stamp_ns| ContactSample { x: 1.0 + 50.0, ..sample(0, stamp_ns) };
        // 50 m in 10 ms: refused, and the source keeps its place.
        assert_eq!(judge(&mut sources, &l, &far(NOW - 1_990_000_000), NOW), Err(ContactRejection::Speed));
        assert!(judge(&mut sources, &l, &sample(0, NOW - 1_980_000_000), NOW).is_ok());
        // A relocalised map: 50 m is followed once 50 m / 20 m/s = 2.5 s have passed.
        assert_eq!(judge(&mut sources, &l, &far(NOW - 1_000_000_000), NOW), Err(ContactRejection::Speed));
        assert!(judge(&mut sources, &l, &far(NOW + 600_000_000), NOW).is_ok());
    }

    #[test]
    fn an_old_sample_is_stale_beyond_the_gap_and_out_of_order_within_it() {
        let (mut sources, l) = (Vec::new(), limits());
        assert!(judge(&mut sources, &l, &sample(0, NOW), NOW).is_ok());
        assert_eq!(judge(&mut sources, &l, &sample(0, NOW - 1_000_000), NOW), Err(ContactRejection::Stamp));
        let stale = NOW - l.stale_ns - 1;
        assert_eq!(judge(&mut sources, &l, &sample(0, stale), NOW), Err(ContactRejection::Stale));
    }

    #[test]
    fn a_flood_of_samples_or_of_source_ids_is_rate_limited() {
        let (mut sources, l) = (Vec::new(), limits());
        let burst = (l.max_rate_hz * BURST_S) as u64;
        let accepted = (1..=10 * burst).filter(|i| judge(&mut sources, &l, &sample(0, *i), NOW).is_ok()).count();
        assert_eq!(accepted as u64, burst, "a burst at one instant gets the bucket, no more");
        // A second later the bucket is full again.
        assert!(judge(&mut sources, &l, &sample(0, 100 * burst), NOW + 1_000_000_000).is_ok());
        for id in 1..l.max_sources as u32 {
            assert!(judge(&mut sources, &l, &sample(id, 5), NOW).is_ok());
        }
        assert_eq!(judge(&mut sources, &l, &sample(999, 5), NOW), Err(ContactRejection::Rate));
        assert_eq!(sources.len(), l.max_sources, "no state for sources past the limit");
    }

    #[test]
    fn slip_samples_are_converted_and_sources_renumbered() {
        let (mut sources, l) = (Vec::new(), limits());
        let slip = ContactSample {
            flags: contact_flags::SLIP,
            slip_ratio: 0.5,
            normal_load_n: 1000.0,
            traction_force_n: 700.0,
            ..sample(77, 5)
        };
        let m = judge(&mut sources, &l, &slip, NOW).unwrap();
        assert_eq!(m.source, 0, "source ids are mapped to dense indices");
        assert!((m.friction - 0.7).abs() < 0.01, "{m:?}");
        let idle = ContactSample { slip_ratio: 0.0, stamp_ns: 6, ..slip };
        assert_eq!(judge(&mut sources, &l, &idle, NOW), Err(ContactRejection::Unobservable));
    }
}
