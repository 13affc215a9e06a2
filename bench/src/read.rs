//! `bench read`: the planner's side. A planner blocks on the map event; when it wakes it
//! takes the newest map from shared memory (dropping any older one it holds), finds
//! the cell under a point and copies it, as the C ABI's `terraspec_map_wait` +
//! `terraspec_map_cell_at` do.
//!
//! Two figures per read: wake-up → cell in hand (what the planner's code costs), and
//! map sent → cell in hand (adds the event's trip through the kernel and the scheduler's
//! wake-up of a blocked thread). A publisher thread plays the daemon with the project's map
//! service and QoS; it waits for each read before it publishes the next map.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::AllocationStrategy;
use terraspec_ipc::map::{cell_flags, Cell, MapHeader};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport;

use super::report::{fmt, Report, Table};
use super::{bench_prefix, machine_report, monotonic_ns, warmup_of, ReadArgs, RunOptions, Summary};

/// Cell edge of the benchmark map (m), the default config's.
const RESOLUTION: f32 = 0.25;
/// Longest wait for one step of the exchange before the run is declared stuck.
const STUCK_AFTER: Duration = Duration::from_secs(5);

/// One read's two durations (ns): wake-up → cell, send → cell.
type ReadTimes = (Vec<f64>, Vec<f64>);

/// Runs the read benchmark.
pub fn run(prefix: &str, args: &ReadArgs, opts: RunOptions) -> Result<Report> {
    let n = opts.iterations_or(2000, 300);
    let warmup = warmup_of(n);
    let names = ServiceNames::new(&bench_prefix(prefix, "read"));
    let (wake, sent) = measure(&names, args.width, args.height, n + warmup)?;
    let wake = Summary::of(&wake, warmup as usize).context("no read was timed")?.scaled(1e-3);
    let sent = Summary::of(&sent, warmup as usize).context("no read was timed")?.scaled(1e-3);
    let mut report = machine_report("terraspec bench read");
    report.header_number("read_threads", 2.0);
    report.header_number("read_map_cells", f64::from(args.width) * f64::from(args.height));
    report.header_number("read_samples", n as f64);
    report.figure("read_p50_us", wake.p50);
    report.figure("read_p99_us", wake.p99);
    report.figure("read_send_to_cell_p50_us", sent.p50);
    report.figure("read_send_to_cell_p99_us", sent.p99);
    let mut table = Table::new(
        &format!("Planner read of one cell, {} × {} map (µs)", args.width, args.height),
        &["span", "p50", "p99", "max"],
    );
    table.row(vec!["event wake-up → cell read".into(), fmt(wake.p50), fmt(wake.p99), fmt(wake.max)]);
    table.row(vec!["map sent → cell read".into(), fmt(sent.p50), fmt(sent.p99), fmt(sent.max)]);
    report.table(table);
    Ok(report)
}

/// Runs the publisher here and the planner in a thread for `total` maps.
fn measure(names: &ServiceNames, width: u32, height: u32, total: u64) -> Result<ReadTimes> {
    let done = Arc::new(AtomicU64::new(0));
    let ready = Arc::new(AtomicBool::new(false));
    let planner = {
        let (service, done, ready) = (names.map(), done.clone(), ready.clone());
        std::thread::spawn(move || plan(&service, total, &done, &ready))
    };
    let published = publish(names, width, height, total, &done, &ready);
    let times = planner.join().map_err(|_| anyhow!("the planner thread panicked"))??;
    published?;
    Ok(times)
}

/// The daemon's side: publish a map, notify, wait until the planner has read it.
fn publish(
    names: &ServiceNames,
    width: u32,
    height: u32,
    total: u64,
    done: &AtomicU64,
    ready: &AtomicBool,
) -> Result<()> {
    let node = transport::create_node("terraspec-bench-map")?;
    let service = transport::map(&node, &names.map())?;
    let events = transport::events(&node, &names.map())?;
    let cells = width as usize * height as usize;
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(cells)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .map_err(|e| anyhow!("map publisher: {e:?}"))?;
    let notifier = events.notifier_builder().create().map_err(|e| anyhow!("map notifier: {e:?}"))?;
    wait_until(|| ready.load(Ordering::Acquire), "the planner to subscribe")?;
    publisher.update_connections().map_err(|e| anyhow!("connecting the planner: {e:?}"))?;
    let mut header = MapHeader {
        origin_x: -f64::from(width) * f64::from(RESOLUTION) / 2.0,
        origin_y: -f64::from(height) * f64::from(RESOLUTION) / 2.0,
        resolution: RESOLUTION,
        width,
        height,
        cell_count: cells as u32,
        ..MapHeader::default()
    };
    for sequence in 1..=total {
        let cell = Cell { observations: sequence as u32, flags: cell_flags::OBSERVED, ..Cell::UNOBSERVED };
        let sample = publisher.loan_slice_uninit(cells).map_err(|e| anyhow!("map loan: {e:?}"))?;
        let mut sample = sample.write_from_fn(|_| cell);
        header.sequence = sequence;
        header.stamp_ns = monotonic_ns();
        *sample.user_header_mut() = header;
        sample.send().map_err(|e| anyhow!("map send: {e:?}"))?;
        notifier.notify().map_err(|e| anyhow!("map event: {e:?}"))?;
        wait_until(|| done.load(Ordering::Acquire) >= sequence, "the planner to read a map")?;
    }
    Ok(())
}

/// The planner: block on the event, take the newest map, read the centre cell.
fn plan(service: &str, total: u64, done: &AtomicU64, ready: &AtomicBool) -> Result<ReadTimes> {
    let node = transport::create_node("terraspec-bench-planner")?;
    let maps = transport::map(&node, service)?;
    let events = transport::events(&node, service)?;
    let subscriber = maps.subscriber_builder().create().map_err(|e| anyhow!("map subscriber: {e:?}"))?;
    let listener = events.listener_builder().create().map_err(|e| anyhow!("map listener: {e:?}"))?;
    let (mut wake_times, mut send_times) = (Vec::with_capacity(total as usize), Vec::with_capacity(total as usize));
    let mut held = None;
    ready.store(true, Ordering::Release);
    while (wake_times.len() as u64) < total {
        let notified = listener.timed_wait(|_| {}, STUCK_AFTER).map_err(|e| anyhow!("map event wait: {e:?}"))?;
        let woke = monotonic_ns();
        if notified == 0 {
            bail!("no map event within {STUCK_AFTER:?}");
        }
        // Keep only the newest map; drop the held one first (two may be borrowed at once).
        let mut fresh = false;
        while let Some(sample) = subscriber.receive().map_err(|e| anyhow!("map receive: {e:?}"))? {
            drop(held.take());
            held = Some(sample);
            fresh = true;
        }
        let Some(sample) = held.as_ref().filter(|_| fresh) else { continue };
        let header = sample.user_header();
        let index = header.cell_index(0.1, 0.1).context("the query point is outside the map")?;
        let cell = *sample.payload().get(index).context("the map is shorter than its header says")?;
        std::hint::black_box(cell);
        let read = monotonic_ns();
        wake_times.push(read.saturating_sub(woke) as f64);
        send_times.push(read.saturating_sub(header.stamp_ns) as f64);
        done.store(header.sequence, Ordering::Release);
    }
    Ok((wake_times, send_times))
}

/// Spins (yielding) until `ok` holds; an error after [`STUCK_AFTER`].
fn wait_until(mut ok: impl FnMut() -> bool, what: &str) -> Result<()> {
    let start = Instant::now();
    while !ok() {
        if start.elapsed() > STUCK_AFTER {
            bail!("waited {STUCK_AFTER:?} for {what}");
        }
        std::hint::spin_loop();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_planner_reads_every_map() {
        let names = ServiceNames::new(&format!("terraspec-test-read-{}", std::process::id()));
        let (wake, sent) = measure(&names, 20, 10, 12).unwrap();
        assert_eq!((wake.len(), sent.len()), (12, 12));
    }
}
