//! Latency figures without allocating in the control loop: a fixed histogram of durations at
//! 0.1 us resolution up to [`MAX_RECORDED_US`], from which exact percentiles (to that
//! resolution) are read at the end of a run.

use std::time::Duration;

/// Resolution of the histogram, ns.
const BUCKET_NS: u64 = 100;
/// Longest duration recorded in its own bucket, us; longer ones land in an overflow bucket
/// (reported as this value). 20 ms is five control periods at 250 Hz.
pub const MAX_RECORDED_US: u64 = 20_000;
const BUCKETS: usize = (MAX_RECORDED_US * 1000 / BUCKET_NS) as usize + 1;

/// A histogram of durations (allocated once, at construction).
#[derive(Clone)]
pub struct LatencyHistogram {
    counts: Vec<u32>,
    n: u64,
    max_ns: u64,
}

impl std::fmt::Debug for LatencyHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatencyHistogram")
            .field("n", &self.n)
            .field("p50_us", &self.percentile_us(50.0))
            .field("p99_us", &self.percentile_us(99.0))
            .finish()
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// An empty histogram.
    pub fn new() -> Self {
        LatencyHistogram {
            counts: vec![0; BUCKETS],
            n: 0,
            max_ns: 0,
        }
    }

    /// Records one duration (no allocation).
    pub fn record(&mut self, d: Duration) {
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        let b = ((ns / BUCKET_NS) as usize).min(BUCKETS - 1);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.n += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Number of durations recorded.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// Longest duration recorded, us.
    pub fn max_us(&self) -> f64 {
        self.max_ns as f64 / 1000.0
    }

    /// The `p`-th percentile (nearest rank), us, to the histogram's resolution (the upper
    /// edge of the bucket); `None` when nothing was recorded.
    pub fn percentile_us(&self, p: f64) -> Option<f64> {
        if self.n == 0 {
            return None;
        }
        let p = if p.is_finite() {
            p.clamp(0.0, 100.0)
        } else {
            50.0
        };
        // Nearest rank: the smallest value with at least p % of the samples at or below it.
        let rank = ((p / 100.0) * self.n as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (b, c) in self.counts.iter().enumerate() {
            seen += u64::from(*c);
            if seen >= rank {
                if b == BUCKETS - 1 {
                    return Some(MAX_RECORDED_US as f64);
                }
                return Some(((b as u64 + 1) * BUCKET_NS) as f64 / 1000.0);
            }
        }
        Some(MAX_RECORDED_US as f64)
    }

    /// `name: value` text of a percentile: one decimal, or `n/a` when empty.
    pub fn figure(&self, p: f64) -> String {
        match self.percentile_us(p) {
            Some(v) => format!("{v:.1}"),
            None => "n/a".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_known_samples() {
        let mut h = LatencyHistogram::new();
        assert_eq!(h.percentile_us(50.0), None);
        assert_eq!(h.figure(99.0), "n/a");
        // 1..=100 us: p50 = 50 us, p99 = 99 us (nearest rank).
        for us in 1..=100u64 {
            h.record(Duration::from_micros(us) - Duration::from_nanos(1));
        }
        assert_eq!(h.count(), 100);
        assert_eq!(h.percentile_us(50.0), Some(50.0));
        assert_eq!(h.percentile_us(99.0), Some(99.0));
        assert_eq!(h.percentile_us(100.0), Some(100.0));
        assert_eq!(h.figure(50.0), "50.0");
    }

    #[test]
    fn long_durations_overflow_into_the_last_bucket() {
        let mut h = LatencyHistogram::new();
        h.record(Duration::from_secs(3));
        assert_eq!(h.percentile_us(50.0), Some(MAX_RECORDED_US as f64));
        assert_eq!(h.max_us(), 3e6);
    }
}
