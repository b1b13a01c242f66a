//! What one 64-byte UDP send over loopback costs the sender, as the autopilot's command send
//! does once per control period (issue 19: the in-flight tick against `autopilot --bench`).
//!
//! A receiver thread either blocks in `recv` (as sitl's socket does between commands) or spins
//! on a non-blocking socket; the sender sends one datagram per period after sleeping, after
//! sleeping then warming the send path 200 us before (one datagram to a socket of its own, as
//! the autopilot's warm-up does), after spinning the whole period, or back to back. First, 5 s
//! of a thread reading the clock in a loop count how often it is stopped without sleeping.
//! Prints `name: value unit` lines (p50, p99 of the send call alone).
//!
//! `cargo run --release -p autopilot --example send_cost [-- SENDS PERIOD_US]`

use autopilot::driver::{warm_send, warm_up_sink};
use autopilot::latency::LatencyHistogram;
use autopilot::scheduler::WARM_UP_LEAD;
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread;
use std::time::{Duration, Instant};

#[derive(Clone, Copy)]
enum Sender {
    Sleeps,
    WarmsThenSpins,
    Spins,
    BackToBack,
}

impl Sender {
    fn name(self) -> &'static str {
        match self {
            Sender::Sleeps => "sleeps",
            Sender::WarmsThenSpins => "warm_send_200us_before",
            Sender::Spins => "spins",
            Sender::BackToBack => "back_to_back",
        }
    }
}

fn spin_until(t: Instant) {
    while Instant::now() < t {
        std::hint::spin_loop();
    }
}

fn run(
    sends: usize,
    period: Duration,
    receiver_spins: bool,
    sender: Sender,
) -> std::io::Result<()> {
    let rx = UdpSocket::bind("127.0.0.1:0")?;
    let to = rx.local_addr()?;
    rx.set_nonblocking(receiver_spins)?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop_rx = Arc::clone(&stop);
    // A blocked receiver wakes on a datagram or on the read timeout (to see `stop`).
    rx.set_read_timeout(Some(Duration::from_millis(100)))?;
    let receiver = thread::spawn(move || {
        let mut buf = [0u8; 512];
        while !stop_rx.load(Ordering::Relaxed) {
            if rx.recv(&mut buf).is_err() && receiver_spins {
                std::hint::spin_loop();
            }
        }
    });
    let tx = UdpSocket::bind("127.0.0.1:0")?;
    tx.connect(to)?;
    // The autopilot's own warm-up socket and send (driver.rs).
    let warm = warm_up_sink().ok_or_else(|| std::io::Error::other("no loopback socket"))?;
    let msg = [1u8; 64];
    // The percentiles of the autopilot's report (nearest rank, 0.1 us buckets).
    let mut costs = LatencyHistogram::new();
    thread::sleep(Duration::from_millis(50));
    let mut slot = Instant::now() + period;
    for _ in 0..sends {
        match sender {
            Sender::Sleeps => thread::sleep(slot.saturating_duration_since(Instant::now())),
            Sender::WarmsThenSpins => {
                thread::sleep(slot.saturating_duration_since(Instant::now() + WARM_UP_LEAD));
                warm_send(&warm);
                spin_until(slot);
            }
            Sender::Spins => spin_until(slot),
            Sender::BackToBack => {}
        }
        let t = Instant::now();
        tx.send(&msg)?;
        costs.record(t.elapsed());
        slot += period;
    }
    stop.store(true, Ordering::Relaxed);
    let _ = receiver.join();
    let name = format!(
        "send_receiver_{}_sender_{}",
        if receiver_spins {
            "spinning"
        } else {
            "blocked"
        },
        sender.name()
    );
    println!("{name}_p50: {} us", costs.figure(50.0));
    println!("{name}_p99: {} us", costs.figure(99.0));
    Ok(())
}

/// How often a thread that never sleeps is stopped anyway (interrupts, and on a VM exits to the
/// hypervisor): reads the clock in a loop for `seconds` and counts the gaps over 10 us.
fn stalls(seconds: f64) {
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut prev = Instant::now();
    let (mut gaps, mut lost, mut longest) = (0u64, Duration::ZERO, Duration::ZERO);
    while prev < end {
        let t = Instant::now();
        let gap = t - prev;
        if gap > Duration::from_micros(10) {
            gaps += 1;
            lost += gap;
            longest = longest.max(gap);
        }
        prev = t;
    }
    println!("stalls_over_10us_per_s: {:.0} 1/s", gaps as f64 / seconds);
    println!(
        "stalls_time_lost: {:.2} %",
        100.0 * lost.as_secs_f64() / seconds
    );
    println!("stalls_longest: {:.1} us", longest.as_secs_f64() * 1e6);
}

fn main() -> std::io::Result<()> {
    let mut args = std::env::args().skip(1);
    let sends: usize = args
        .next()
        .and_then(|s| s.parse().ok())
        .unwrap_or(250)
        .max(1);
    let period_us: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let period = Duration::from_micros(period_us);
    println!("sends: {sends}\nperiod_us: {period_us}");
    stalls(5.0);
    for receiver_spins in [false, true] {
        for sender in [
            Sender::Sleeps,
            Sender::WarmsThenSpins,
            Sender::Spins,
            Sender::BackToBack,
        ] {
            run(sends, period, receiver_spins, sender)?;
        }
    }
    Ok(())
}
