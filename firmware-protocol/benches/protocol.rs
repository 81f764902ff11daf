//! Criterion benches: encoding and streaming-decoding full sample batches (samples/s).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use onepix_firmware_protocol::{
    HostDecoder, Message, SampleBatch, MAX_BATCH_SAMPLES, MAX_WIRE_FRAME_LEN,
};
use std::hint::black_box;

const BATCHES: usize = 64;

fn stream() -> Vec<u8> {
    let mut out = Vec::new();
    let mut buf = [0u8; MAX_WIRE_FRAME_LEN];
    for b in 0..BATCHES {
        let first = (b * MAX_BATCH_SAMPLES) as u64;
        let samples: Vec<i32> = (0..MAX_BATCH_SAMPLES as i32)
            .map(|i| i * 257 - 30_000)
            .collect();
        let n = SampleBatch::encode_frame_from(1, first, &samples, &mut buf).unwrap();
        out.extend_from_slice(&buf[..n]);
    }
    out
}

fn benches(c: &mut Criterion) {
    let samples = (BATCHES * MAX_BATCH_SAMPLES) as u64;
    let mut g = c.benchmark_group("sample_batch");
    g.throughput(Throughput::Elements(samples));

    let wire = stream();
    g.bench_function("decode_stream", |b| {
        b.iter(|| {
            let mut dec = HostDecoder::new();
            let mut got = 0usize;
            dec.feed_messages(black_box(&wire), |r| {
                if let Ok(e) = r {
                    if let Message::SampleBatch(batch) = e.message {
                        got += batch.len();
                    }
                }
            });
            assert_eq!(got as u64, samples);
        })
    });

    let data: Vec<i32> = (0..MAX_BATCH_SAMPLES as i32).collect();
    g.bench_function("encode_frames", |b| {
        let mut buf = [0u8; MAX_WIRE_FRAME_LEN];
        b.iter(|| {
            for k in 0..BATCHES {
                let first = (k * MAX_BATCH_SAMPLES) as u64;
                black_box(
                    SampleBatch::encode_frame_from(1, first, black_box(&data), &mut buf).unwrap(),
                );
            }
        })
    });
    g.finish();
}

criterion_group!(protocol, benches);
criterion_main!(protocol);
