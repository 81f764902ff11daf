//! Prometheus text exposition, hand-written: a few counters, gauges and one histogram do not
//! justify a metrics framework.

use crate::views::ProgressView;
use onepix_acquire::{RunRecord, RunState};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// Upper bounds of the request latency buckets, seconds.
const BUCKETS_S: [f64; 12] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0,
];

/// The daemon's counters.
#[derive(Debug, Default)]
pub struct Metrics {
    buckets: [AtomicU64; BUCKETS_S.len()],
    request_count: AtomicU64,
    request_sum_us: AtomicU64,
    by_status: Mutex<BTreeMap<u16, u64>>,
    /// Latest pattern rate of the running run, stored as f64 bits.
    rate_bits: AtomicU64,
    live_dropped: AtomicU64,
    finished_patterns: AtomicU64,
}

impl Metrics {
    /// Count one answered request.
    pub fn observe_request(&self, status: u16, latency: Duration) {
        let s = latency.as_secs_f64();
        for (bucket, bound) in self.buckets.iter().zip(BUCKETS_S) {
            if s <= bound {
                bucket.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.request_count.fetch_add(1, Ordering::Relaxed);
        self.request_sum_us.fetch_add(
            u64::try_from(latency.as_micros()).unwrap_or(u64::MAX),
            Ordering::Relaxed,
        );
        let mut map = self.by_status.lock().unwrap_or_else(|e| e.into_inner());
        *map.entry(status).or_insert(0) += 1;
    }

    /// Record a progress event of the running run.
    pub fn observe_progress(&self, p: &ProgressView) {
        self.rate_bits.store(p.rate_hz.to_bits(), Ordering::Relaxed);
        self.live_dropped.store(p.dropped, Ordering::Relaxed);
    }

    /// Record the end of a run.
    pub fn observe_finished(&self, r: &RunRecord) {
        self.rate_bits.store(0f64.to_bits(), Ordering::Relaxed);
        self.live_dropped.store(0, Ordering::Relaxed);
        self.finished_patterns
            .fetch_add(r.counts.patterns_done, Ordering::Relaxed);
    }

    /// The exposition text, given every known run.
    pub fn render<'a>(&self, runs: impl Iterator<Item = &'a RunRecord>) -> String {
        let mut by_state: BTreeMap<&'static str, u64> = [
            RunState::Queued,
            RunState::Running,
            RunState::Paused,
            RunState::Completed,
            RunState::Failed,
            RunState::Cancelled,
            RunState::Interrupted,
        ]
        .iter()
        .map(|s| (s.name(), 0))
        .collect();
        let mut dropped = self.live_dropped.load(Ordering::Relaxed);
        for r in runs {
            *by_state.entry(r.state.name()).or_insert(0) += 1;
            if r.state.is_final() {
                dropped += r.counts.samples_dropped;
            }
        }
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# HELP onepix_runs Runs known to the daemon, by state."
        );
        let _ = writeln!(out, "# TYPE onepix_runs gauge");
        for (state, n) in &by_state {
            let _ = writeln!(out, "onepix_runs{{state=\"{state}\"}} {n}");
        }
        let rate = f64::from_bits(self.rate_bits.load(Ordering::Relaxed));
        let _ = writeln!(
            out,
            "# HELP onepix_patterns_per_second Binary pattern rate of the running run."
        );
        let _ = writeln!(out, "# TYPE onepix_patterns_per_second gauge");
        let _ = writeln!(out, "onepix_patterns_per_second {rate}");
        let _ = writeln!(
            out,
            "# HELP onepix_patterns_total Binary patterns measured by runs that ended since start."
        );
        let _ = writeln!(out, "# TYPE onepix_patterns_total counter");
        let _ = writeln!(
            out,
            "onepix_patterns_total {}",
            self.finished_patterns.load(Ordering::Relaxed)
        );
        let _ = writeln!(
            out,
            "# HELP onepix_dropped_samples_total Samples missing from batch attempts, all runs."
        );
        let _ = writeln!(out, "# TYPE onepix_dropped_samples_total counter");
        let _ = writeln!(out, "onepix_dropped_samples_total {dropped}");
        let _ = writeln!(
            out,
            "# HELP onepix_http_requests_total HTTP requests answered, by status."
        );
        let _ = writeln!(out, "# TYPE onepix_http_requests_total counter");
        for (status, n) in self
            .by_status
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            let _ = writeln!(out, "onepix_http_requests_total{{status=\"{status}\"}} {n}");
        }
        let _ = writeln!(
            out,
            "# HELP onepix_http_request_duration_seconds Time to the response head."
        );
        let _ = writeln!(out, "# TYPE onepix_http_request_duration_seconds histogram");
        for (bucket, bound) in self.buckets.iter().zip(BUCKETS_S) {
            let _ = writeln!(
                out,
                "onepix_http_request_duration_seconds_bucket{{le=\"{bound}\"}} {}",
                bucket.load(Ordering::Relaxed)
            );
        }
        let count = self.request_count.load(Ordering::Relaxed);
        let _ = writeln!(
            out,
            "onepix_http_request_duration_seconds_bucket{{le=\"+Inf\"}} {count}"
        );
        let _ = writeln!(
            out,
            "onepix_http_request_duration_seconds_sum {}",
            self.request_sum_us.load(Ordering::Relaxed) as f64 / 1e6
        );
        let _ = writeln!(out, "onepix_http_request_duration_seconds_count {count}");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative() {
        let m = Metrics::default();
        m.observe_request(200, Duration::from_micros(700));
        m.observe_request(404, Duration::from_millis(30));
        let text = m.render(std::iter::empty());
        assert!(text.contains("onepix_http_request_duration_seconds_bucket{le=\"0.001\"} 1"));
        assert!(text.contains("onepix_http_request_duration_seconds_bucket{le=\"0.05\"} 2"));
        assert!(text.contains("onepix_http_request_duration_seconds_count 2"));
        assert!(text.contains("onepix_http_requests_total{status=\"404\"} 1"));
        assert!(text.contains("onepix_runs{state=\"queued\"} 0"));
    }
}
