//! Bounded loopback load test (not in the default run; CI time matters):
//!
//! ```text
//! cargo test -p onepix-daemon --test load -- --ignored --nocapture
//! ```
//!
//! 200 clients poll a run's status (every `LOAD_INTERVAL_MS`, default 50 ms) and one client
//! follows its SSE stream while the simulated bench acquires a 256×256 differential plan at
//! real-time pace (131,072 patterns at 105 µs ≈ 13.8 s). Every request goes to 127.0.0.1 and the
//! test ends by itself after the run ends or 40 s, whichever is first.

mod common;

use common::{read_sse, sim_config, TestServer};
use serde_json::json;
use std::time::{Duration, Instant};

const CLIENTS: usize = 200;
const LIMIT: Duration = Duration::from_secs(40);

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "load test: ~15 s of real-time acquisition under 200 polling clients"]
async fn load_200_pollers_and_one_sse_subscriber_during_a_real_time_run() {
    let interval_ms: u64 = std::env::var("LOAD_INTERVAL_MS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50);
    let dir = tempfile::tempdir().unwrap();
    let server = std::sync::Arc::new(TestServer::start(dir.path(), sim_config(true), None).await);
    let id = server.create(json!({"size": 256})).await;
    let started = Instant::now();

    let sse = {
        let server = server.clone();
        let id = id.clone();
        tokio::spawn(async move {
            let r = server.get(&format!("/acquisitions/{id}/events")).await;
            read_sse(r, |e| e.event == "state" && e.data["final"] == true).await
        })
    };
    let mut pollers = Vec::new();
    for _ in 0..CLIENTS {
        let server = server.clone();
        let url = server.url(&format!("/acquisitions/{id}"));
        pollers.push(tokio::spawn(async move {
            let mut latencies_us = Vec::new();
            let mut errors = 0u64;
            let mut finished = false;
            while !finished && started.elapsed() < LIMIT {
                let t = Instant::now();
                match server.client.get(&url).send().await {
                    Ok(r) => {
                        let ok = r.status().is_success();
                        let body: serde_json::Value = r.json().await.unwrap_or_default();
                        latencies_us.push(t.elapsed().as_micros() as u64);
                        if !ok {
                            errors += 1;
                        }
                        let state = body["state"].as_str().unwrap_or("");
                        finished = ["completed", "failed", "cancelled"].contains(&state);
                    }
                    Err(_) => errors += 1,
                }
                tokio::time::sleep(Duration::from_millis(interval_ms)).await;
            }
            (latencies_us, errors)
        }));
    }
    let mut all = Vec::new();
    let mut errors = 0;
    for p in pollers {
        let (l, e) = p.await.unwrap();
        all.extend(l);
        errors += e;
    }
    let wall_s = started.elapsed().as_secs_f64();
    let events = sse.await.unwrap();
    all.sort_unstable();
    let run = server.run(&id).await;
    let progress_events = events.iter().filter(|e| e.event == "progress").count();
    let previews = events.iter().filter(|e| e.event == "preview").count();
    println!("load: {CLIENTS} clients, poll interval {interval_ms} ms, {wall_s:.1} s wall");
    println!(
        "requests {} ({:.0}/s), errors {errors}",
        all.len(),
        all.len() as f64 / wall_s
    );
    println!(
        "status latency µs: p50 {} p90 {} p99 {} p99.9 {} max {}",
        percentile(&all, 50.0),
        percentile(&all, 90.0),
        percentile(&all, 99.0),
        percentile(&all, 99.9),
        all.last().copied().unwrap_or(0)
    );
    println!(
        "run: state {}, patterns {} in {} s ({} patterns/s), dropped {}, retried {}",
        run["state"],
        run["progress"]["patterns_done"],
        run["results"]["elapsed_s"],
        run["results"]["patterns_per_s"],
        run["counts"]["samples_dropped"],
        run["counts"]["batches_retried"]
    );
    println!(
        "sse: {} events ({progress_events} progress, {previews} previews)",
        events.len()
    );
    assert_eq!(errors, 0);
    assert_eq!(run["state"], "completed", "{run}");
    assert_eq!(run["counts"]["samples_dropped"], 0);
    assert_eq!(run["counts"]["batches_retried"], 0);
    assert_eq!(events.last().unwrap().data["state"], "completed");
    let server = std::sync::Arc::try_unwrap(server).ok().unwrap();
    server.shutdown().await.unwrap();
}
