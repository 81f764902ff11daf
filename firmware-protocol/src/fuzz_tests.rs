//! Fuzz-style properties over random and mutated byte streams: the decoder never panics, every
//! message it returns is one that was sent, and no sample is attributed to the wrong trigger.

use crate::strategies;
use crate::*;
use proptest::collection::vec;
use proptest::prelude::*;
use std::vec::Vec;

/// A stream damage, positions given as fractions of the stream length (0..=65535).
#[derive(Debug, Clone)]
enum Mutation {
    FlipBit {
        at: u16,
        bit: u8,
    },
    SetByte {
        at: u16,
        value: u8,
    },
    InsertZero {
        at: u16,
    },
    Insert {
        at: u16,
        bytes: Vec<u8>,
    },
    /// Removes a range (a truncated frame, or a splice of one frame's head onto another's tail).
    Delete {
        at: u16,
        len: u16,
    },
    /// Copies a range of the stream to another place (a frame's middle inside another frame).
    Transplant {
        from: u16,
        len: u16,
        to: u16,
    },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<u16>(), 0u8..8).prop_map(|(at, bit)| Mutation::FlipBit { at, bit }),
        (any::<u16>(), any::<u8>()).prop_map(|(at, value)| Mutation::SetByte { at, value }),
        any::<u16>().prop_map(|at| Mutation::InsertZero { at }),
        (any::<u16>(), vec(any::<u8>(), 1..40))
            .prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        (any::<u16>(), 1u16..600).prop_map(|(at, len)| Mutation::Delete { at, len }),
        (any::<u16>(), 1u16..300, any::<u16>()).prop_map(|(from, len, to)| Mutation::Transplant {
            from,
            len,
            to
        }),
    ]
}

fn pos(frac: u16, len: usize) -> usize {
    (usize::from(frac) * len) / 65536
}

fn apply(stream: &mut Vec<u8>, m: &Mutation) {
    if stream.is_empty() {
        return;
    }
    let n = stream.len();
    match m {
        Mutation::FlipBit { at, bit } => stream[pos(*at, n)] ^= 1 << bit,
        Mutation::SetByte { at, value } => stream[pos(*at, n)] = *value,
        Mutation::InsertZero { at } => stream.insert(pos(*at, n), 0),
        Mutation::Insert { at, bytes } => {
            let p = pos(*at, n);
            stream.splice(p..p, bytes.iter().copied());
        }
        Mutation::Delete { at, len } => {
            let p = pos(*at, n);
            let end = (p + usize::from(*len)).min(n);
            stream.drain(p..end);
        }
        Mutation::Transplant { from, len, to } => {
            let p = pos(*from, n);
            let end = (p + usize::from(*len)).min(n);
            let piece: Vec<u8> = stream[p..end].to_vec();
            let q = pos(*to, n);
            stream.splice(q..q, piece);
        }
    }
}

fn encode_stream(msgs: &[(Message, u16)]) -> (Vec<u8>, Vec<core::ops::Range<usize>>) {
    let mut stream = Vec::new();
    let mut spans = Vec::new();
    let mut buf = [0u8; MAX_WIRE_FRAME_LEN];
    for (m, tag) in msgs {
        let n = m.encode_frame(*tag, &mut buf).unwrap();
        spans.push(stream.len()..stream.len() + n);
        stream.extend_from_slice(&buf[..n]);
    }
    (stream, spans)
}

fn decode_stream(bytes: &[u8]) -> (Vec<Envelope>, DecoderStats) {
    let mut dec = HostDecoder::new();
    let mut got = Vec::new();
    dec.feed_messages(bytes, |r| {
        if let Ok(e) = r {
            got.push(e);
        }
    });
    (got, dec.stats())
}

/// The sample a simulated device reads at trigger `seq`: any misattribution changes it.
fn sample_of(seq: u64) -> i32 {
    (seq.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 33) as i32
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in vec(any::<u8>(), 0..3000)) {
        let mut host = HostDecoder::new();
        let mut device = DeviceDecoder::new();
        let mut tiny = FrameDecoder::<3>::new();
        let mut none = FrameDecoder::<0>::new();
        let mut results = 0u64;
        for &b in &bytes {
            results += u64::from(host.push_message(b).is_some());
            let _ = device.push_message(b);
            let _ = tiny.push(b);
            let _ = none.push(b);
        }
        let s = host.stats();
        prop_assert_eq!(s.frames + s.lost_frames(), results);
        prop_assert!(results <= bytes.iter().filter(|&&b| b == 0).count() as u64);
        prop_assert_eq!(none.stats().frames, 0);
    }

    #[test]
    fn mutated_streams_only_yield_sent_messages(
        msgs in vec((strategies::message(), any::<u16>()), 1..10),
        muts in vec(mutation(), 1..6),
    ) {
        let sent: Vec<Envelope> =
            msgs.iter().map(|&(message, tag)| Envelope { tag, message }).collect();
        let (mut stream, _) = encode_stream(&msgs);
        for m in &muts {
            apply(&mut stream, m);
        }
        let (got, _) = decode_stream(&stream);
        for e in &got {
            prop_assert!(sent.contains(e), "decoded a message that was never sent: {:?}", e);
        }
    }

    #[test]
    fn clean_stream_decodes_fully_in_any_chunking(
        msgs in vec((strategies::message(), any::<u16>()), 1..10),
        chunk in 1usize..300,
    ) {
        let (stream, _) = encode_stream(&msgs);
        let mut dec = HostDecoder::new();
        let mut got = Vec::new();
        for piece in stream.chunks(chunk) {
            dec.feed_messages(piece, |r| got.push(r));
        }
        let want: Vec<Result<Envelope, FrameError>> =
            msgs.iter().map(|&(message, tag)| Ok(Envelope { tag, message })).collect();
        prop_assert_eq!(got, want);
        prop_assert_eq!(dec.stats().lost_frames(), 0);
    }

    #[test]
    fn one_bit_flip_costs_only_the_frames_it_touches(
        msgs in vec((strategies::message(), any::<u16>()), 2..8),
        at in any::<u16>(),
        bit in 0u8..8,
    ) {
        let (mut stream, spans) = encode_stream(&msgs);
        let p = pos(at, stream.len());
        stream[p] ^= 1 << bit;
        // Idle fill after the last frame, so a flip of the final delimiter is reported too.
        stream.push(0);
        // The frame holding p is lost; flipping its delimiter merges it with the next one.
        let hit = spans.iter().position(|s| s.contains(&p)).unwrap();
        let on_delimiter = p + 1 == spans[hit].end;
        let (got, stats) = decode_stream(&stream);
        let want: Vec<Envelope> = msgs
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != hit && !(on_delimiter && i == hit + 1))
            .map(|(_, &(message, tag))| Envelope { tag, message })
            .collect();
        prop_assert_eq!(got, want);
        prop_assert!(stats.lost_frames() >= 1);
    }

    #[test]
    fn corrupted_acquisition_never_misattributes_a_sample(
        batch_lens in vec(1usize..=MAX_BATCH_SAMPLES, 2..12),
        muts in vec(mutation(), 0..8),
    ) {
        // A device stream: consecutive batches, every sample a function of its trigger number.
        let mut batches = Vec::new();
        let mut seq = 0u64;
        for len in &batch_lens {
            let samples: Vec<i32> = (seq..seq + *len as u64).map(sample_of).collect();
            batches.push((Message::from(SampleBatch::new(seq, &samples).unwrap()), 3u16));
            seq += *len as u64;
        }
        let total = seq;
        let (mut stream, _) = encode_stream(&batches);
        for m in &muts {
            apply(&mut stream, m);
        }
        let (got, stats) = decode_stream(&stream);
        let mut tracker = SequenceTracker::new();
        let mut kept = 0u64;
        for e in &got {
            prop_assert_eq!(e.tag, 3);
            let Message::SampleBatch(b) = e.message else {
                return Err(TestCaseError::fail("non-batch message from a batch stream"));
            };
            prop_assert!(batches.iter().any(|(m, _)| *m == e.message), "batch never sent");
            for (i, &s) in b.samples().iter().enumerate() {
                prop_assert_eq!(s, sample_of(b.first_seq() + i as u64));
            }
            let check = tracker.observe_batch(&b);
            kept += check.fresh_samples(b.samples()).len() as u64;
        }
        tracker.finish(total);
        prop_assert_eq!(tracker.received(), kept);
        prop_assert_eq!(tracker.received() + tracker.missed(), total);
        if muts.is_empty() {
            prop_assert_eq!(tracker.missed(), 0);
            prop_assert_eq!(stats.lost_frames(), 0);
        }
    }
}
