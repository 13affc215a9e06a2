//! `bench transport`: how long a camera frame takes to reach its reader, iceoryx2 against a
//! Unix domain socket, for 1, 8 and 25 MB frames.
//!
//! iceoryx2 (the project's frames service and QoS): the clock starts before the publisher
//! loans a sample and stops when a busy-polling subscriber in another thread sees its
//! header. The pixels stay where the camera wrote them in shared memory; nothing copies
//! them, which is the claim measured. The peer is the same frame written through a
//! `UnixStream` pair: the clock starts before the first byte is written and stops when the
//! reader holds the last one (a socket reader cannot use a frame before that). Each send
//! waits for the reader, so every sample is one frame's latency, not a pipelined rate. A
//! plain `memcpy` of the frame, timed alone, shows what bounds the socket.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::AllocationStrategy;
use terraspec_ipc::frame::FrameHeader;
use terraspec_ipc::transport;

use super::report::{fmt, Report, Table};
use super::{bench_prefix, machine_report, monotonic_ns, warmup_of, RunOptions, Summary};

/// Frame sizes: about a 640 × 480 × 3 camera, a 1920 × 1080 × 4 one and 4K RGB.
const SIZES: [(&str, usize); 3] = [("1mb", 1_000_000), ("8mb", 8_000_000), ("25mb", 25_000_000)];
/// Longest wait for the reader to take one frame before the run is declared stuck.
const STUCK_AFTER: Duration = Duration::from_secs(5);
/// The socket copies whole frames through the kernel; this many times fewer samples keeps
/// its share of the run near the iceoryx2 share.
const SOCKET_SAMPLE_DIVISOR: u64 = 20;

/// Runs the transport benchmark.
pub fn run(prefix: &str, opts: RunOptions) -> Result<Report> {
    let iox_n = opts.iterations_or(5000, 500);
    let uds_n = (iox_n / SOCKET_SAMPLE_DIVISOR).max(30);
    let mut report = machine_report("terraspec bench transport");
    report.header_number("transport_threads", 2.0);
    report.header_number("transport_iceoryx2_samples", iox_n as f64);
    report.header_number("transport_uds_samples", uds_n as f64);
    let mut table = Table::new(
        "Frame delivery latency (µs): iceoryx2 zero-copy vs Unix domain socket copy",
        &["frame", "iceoryx2 p50", "iceoryx2 p99", "UDS p50", "UDS p99", "UDS / iceoryx2 (p50)", "memcpy p50"],
    );
    let base = bench_prefix(prefix, "transport");
    for (label, size) in SIZES {
        let iox = iceoryx2_latency(&format!("{base}/{label}"), size, iox_n)?.scaled(1e-3);
        let uds = socket_latency(size, uds_n)?.scaled(1e-3);
        let copy = memcpy_time(size, uds_n)?.scaled(1e-3);
        let ratio = uds.p50 / iox.p50;
        report.figure(&format!("transport_{label}_p50_us"), iox.p50);
        report.figure(&format!("transport_{label}_p99_us"), iox.p99);
        report.figure(&format!("transport_{label}_uds_p50_us"), uds.p50);
        report.figure(&format!("transport_{label}_uds_p99_us"), uds.p99);
        report.figure(&format!("transport_{label}_ratio_vs_uds"), ratio);
        report.figure(&format!("transport_{label}_memcpy_p50_us"), copy.p50);
        table.row(vec![
            format!("{} MB", size / 1_000_000),
            fmt(iox.p50),
            fmt(iox.p99),
            fmt(uds.p50),
            fmt(uds.p99),
            format!("{}×", fmt(ratio)),
            fmt(copy.p50),
        ]);
    }
    report.table(table);
    report.note("iceoryx2: loan → header seen by a busy-polling subscriber thread (payload untouched: zero-copy).");
    report.note("UDS: first byte written → last byte read by the reader thread; each frame waits for the reader.");
    Ok(report)
}

/// Loan → header seen, `n` measured samples after a warm-up (ns).
fn iceoryx2_latency(service: &str, size: usize, n: u64) -> Result<Summary> {
    let warmup = warmup_of(n);
    let total = n + warmup;
    let seen = Arc::new(AtomicU64::new(0));
    let ready = Arc::new(AtomicBool::new(false));
    let stop = Arc::new(AtomicBool::new(false));
    let receiver = {
        let (service, seen, ready, stop) = (service.to_string(), seen.clone(), ready.clone(), stop.clone());
        std::thread::spawn(move || receive_frames(&service, total, &seen, &ready, &stop))
    };
    let sent = send_frames(service, size, total, &seen, &ready);
    stop.store(true, Ordering::Relaxed);
    let latencies = receiver.join().map_err(|_| anyhow!("the frame receiver panicked"))??;
    sent?;
    Summary::of(&latencies, warmup as usize).context("no frame was received")
}

/// The subscriber thread: busy-polls, records `now - stamp` per frame, acknowledges it.
fn receive_frames(
    service: &str,
    total: u64,
    seen: &AtomicU64,
    ready: &AtomicBool,
    stop: &AtomicBool,
) -> Result<Vec<f64>> {
    let node = transport::create_node("terraspec-bench-rx")?;
    let frames = transport::frames(&node, service)?;
    let subscriber = frames.subscriber_builder().create().map_err(|e| anyhow!("frame subscriber: {e:?}"))?;
    let mut latencies = Vec::with_capacity(total as usize);
    ready.store(true, Ordering::Release);
    while !stop.load(Ordering::Relaxed) {
        match subscriber.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
            Some(sample) => {
                let now = monotonic_ns();
                let header = sample.user_header();
                latencies.push(now.saturating_sub(header.stamp_ns) as f64);
                seen.store(header.sequence, Ordering::Release);
            }
            None => std::hint::spin_loop(),
        }
    }
    Ok(latencies)
}

/// The publisher: one frame at a time, each after the reader took the previous one.
fn send_frames(service: &str, size: usize, total: u64, seen: &AtomicU64, ready: &AtomicBool) -> Result<()> {
    let node = transport::create_node("terraspec-bench-tx")?;
    let frames = transport::frames(&node, service)?;
    let publisher = frames
        .publisher_builder()
        .initial_max_slice_len(size)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(1)
        .create()
        .map_err(|e| anyhow!("frame publisher for {size} bytes: {e:?}"))?;
    wait_for(|| ready.load(Ordering::Acquire), "the frame subscriber")?;
    publisher.update_connections().map_err(|e| anyhow!("connecting the subscriber: {e:?}"))?;
    for sequence in 1..=total {
        let start = monotonic_ns();
        let mut sample = publisher.loan_slice_uninit(size).map_err(|e| anyhow!("loan: {e:?}"))?;
        *sample.user_header_mut() = FrameHeader { sequence, stamp_ns: start, ..FrameHeader::default() };
        // SAFETY: the payload is shared memory the OS zero-filled when the service was
        // created, so every byte is initialised; a camera would have written its pixels here
        // and a zero-copy transport does not touch them, which is what this measures.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
        wait_for(|| seen.load(Ordering::Acquire) >= sequence, "the frame subscriber to take a frame")?;
    }
    Ok(())
}

/// Spins until `done` holds; an error after [`STUCK_AFTER`].
fn wait_for(mut done: impl FnMut() -> bool, what: &str) -> Result<()> {
    let start = Instant::now();
    while !done() {
        if start.elapsed() > STUCK_AFTER {
            bail!("waited {STUCK_AFTER:?} for {what}");
        }
        std::hint::spin_loop();
    }
    Ok(())
}

/// First byte written → last byte read through a `UnixStream` pair (ns).
fn socket_latency(size: usize, n: u64) -> Result<Summary> {
    let warmup = warmup_of(n);
    let total = n + warmup;
    let (mut writer, mut reader) = UnixStream::pair().context("socket pair")?;
    reader.set_read_timeout(Some(STUCK_AFTER)).context("socket timeout")?;
    writer.set_read_timeout(Some(STUCK_AFTER)).context("socket timeout")?;
    let reading = std::thread::spawn(move || -> Result<Vec<f64>> {
        let mut frame = vec![0u8; size];
        let mut stamp = [0u8; 8];
        let mut latencies = Vec::with_capacity(total as usize);
        for _ in 0..total {
            reader.read_exact(&mut stamp).context("reading a frame header")?;
            reader.read_exact(&mut frame).context("reading a frame")?;
            latencies.push(monotonic_ns().saturating_sub(u64::from_le_bytes(stamp)) as f64);
            reader.write_all(&[1]).context("acknowledging a frame")?;
        }
        std::hint::black_box(&frame);
        Ok(latencies)
    });
    let pixels: Vec<u8> = (0..size).map(|i| (i % 251) as u8).collect();
    let mut ack = [0u8; 1];
    let written = (0..total).try_for_each(|_| -> Result<()> {
        writer.write_all(&monotonic_ns().to_le_bytes()).context("writing a frame header")?;
        writer.write_all(&pixels).context("writing a frame")?;
        writer.read_exact(&mut ack).context("waiting for the reader")?;
        Ok(())
    });
    drop(writer);
    let latencies = reading.join().map_err(|_| anyhow!("the socket reader panicked"))??;
    written?;
    Summary::of(&latencies, warmup as usize).context("no frame was read")
}

/// One warm `memcpy` of a frame into another buffer (ns).
fn memcpy_time(size: usize, n: u64) -> Result<Summary> {
    let source: Vec<u8> = (0..size).map(|i| (i % 251) as u8).collect();
    let mut dest = vec![0u8; size];
    let warmup = warmup_of(n);
    let times: Vec<f64> = (0..n + warmup)
        .map(|_| {
            let start = Instant::now();
            dest.copy_from_slice(std::hint::black_box(&source));
            std::hint::black_box(&dest);
            start.elapsed().as_nanos() as f64
        })
        .collect();
    Summary::of(&times, warmup as usize).context("no copy was timed")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_transports_deliver_small_frames() {
        let iox = iceoryx2_latency(&format!("terraspec-test-transport-{}", std::process::id()), 4096, 20).unwrap();
        assert_eq!(iox.n, 20);
        let uds = socket_latency(4096, 20).unwrap();
        assert_eq!(uds.n, 20);
        assert!(iox.p50 > 0.0 && uds.p50 > 0.0);
    }
}
