//! Host-side bookkeeping of trigger sequence numbers and request tags.

use core::ops::Range;

/// How one batch relates to the batches before it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BatchCheck {
    /// Triggers skipped between the previous batch and this one (missed by the device).
    pub missed: Range<u64>,
    /// Leading samples of this batch already received before (repeats), to be ignored.
    pub repeated: usize,
    /// Sequence numbers of this batch's samples not seen before.
    pub fresh: Range<u64>,
}

impl BatchCheck {
    /// The fresh part of the batch's samples (the slice after the repeated ones).
    pub fn fresh_samples<'a, T>(&self, samples: &'a [T]) -> &'a [T] {
        samples.get(self.repeated..).unwrap_or(&[])
    }

    /// Number of triggers skipped before this batch.
    pub fn missed_count(&self) -> u64 {
        self.missed.end - self.missed.start
    }

    /// True when the batch continues exactly where the previous one ended.
    pub fn is_contiguous(&self) -> bool {
        self.missed.is_empty() && self.repeated == 0
    }
}

/// Follows (first_seq, count) of successive batches and tallies gaps and repeats.
///
/// Transports keep order, so sequence numbers only grow: a batch starting below the next expected
/// number repeats samples already received (a retransmission), and its repeated part is ignored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SequenceTracker {
    next: u64,
    received: u64,
    missed: u64,
    repeated: u64,
}

impl SequenceTracker {
    /// A tracker expecting trigger 0 first (sequence numbers restart at every Arm).
    pub const fn new() -> Self {
        Self::starting_at(0)
    }

    /// A tracker expecting trigger `seq` first.
    pub const fn starting_at(seq: u64) -> Self {
        Self {
            next: seq,
            received: 0,
            missed: 0,
            repeated: 0,
        }
    }

    /// Records a batch of `count` samples starting at trigger `first_seq`.
    pub fn observe(&mut self, first_seq: u64, count: usize) -> BatchCheck {
        let end = first_seq.saturating_add(count as u64);
        let missed = if first_seq > self.next {
            self.next..first_seq
        } else {
            self.next..self.next
        };
        let fresh_start = first_seq.max(self.next);
        let fresh = fresh_start..end.max(fresh_start);
        let repeated = count - (fresh.end - fresh.start) as usize;
        self.missed += missed.end - missed.start;
        self.repeated += repeated as u64;
        self.received += fresh.end - fresh.start;
        self.next = self.next.max(end);
        BatchCheck {
            missed,
            repeated,
            fresh,
        }
    }

    /// Records a decoded [`crate::SampleBatch`].
    pub fn observe_batch(&mut self, batch: &crate::SampleBatch) -> BatchCheck {
        self.observe(batch.first_seq(), batch.len())
    }

    /// Closes a run that should have had `total` triggers; returns (and counts) the missing tail.
    pub fn finish(&mut self, total: u64) -> Range<u64> {
        let tail = self.next..total.max(self.next);
        self.missed += tail.end - tail.start;
        self.next = tail.end;
        tail
    }

    /// Sequence number the next batch should start at.
    pub const fn next_expected(&self) -> u64 {
        self.next
    }

    /// Distinct triggers with a sample so far.
    pub const fn received(&self) -> u64 {
        self.received
    }

    /// Triggers skipped so far.
    pub const fn missed(&self) -> u64 {
        self.missed
    }

    /// Samples received more than once so far.
    pub const fn repeated(&self) -> u64 {
        self.repeated
    }
}

/// Hands out request tags 1, 2, …, 65535, 1, …; tag 0 is left for unsolicited device frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TagCounter {
    last: u16,
}

impl TagCounter {
    /// A counter whose first tag is 1.
    pub const fn new() -> Self {
        Self { last: 0 }
    }

    /// The next tag, never 0.
    #[allow(clippy::should_implement_trait)] // an endless counter, not an iterator
    pub fn next(&mut self) -> u16 {
        self.last = self.last.checked_add(1).unwrap_or(1);
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contiguous_batches_have_no_gap() {
        let mut t = SequenceTracker::new();
        assert!(t.observe(0, 10).is_contiguous());
        assert!(t.observe(10, 5).is_contiguous());
        assert_eq!((t.received(), t.missed(), t.repeated()), (15, 0, 0));
        assert_eq!(t.next_expected(), 15);
    }

    #[test]
    fn gap_is_reported_as_missed_range() {
        let mut t = SequenceTracker::new();
        t.observe(0, 4);
        let c = t.observe(7, 3);
        assert_eq!(c.missed, 4..7);
        assert_eq!(c.missed_count(), 3);
        assert_eq!(c.fresh, 7..10);
        assert_eq!((t.received(), t.missed()), (7, 3));
    }

    #[test]
    fn overlapping_batch_skips_repeated_head() {
        let mut t = SequenceTracker::new();
        t.observe(0, 5);
        let c = t.observe(3, 4);
        assert_eq!(c.repeated, 2);
        assert_eq!(c.fresh, 5..7);
        assert_eq!(c.fresh_samples(&[30, 40, 50, 60]), &[50, 60]);
        let full_repeat = t.observe(0, 3);
        assert_eq!(full_repeat.repeated, 3);
        assert!(full_repeat.fresh.is_empty());
        assert_eq!(full_repeat.fresh_samples(&[1, 2, 3]), &[] as &[i32]);
        assert_eq!((t.received(), t.missed(), t.repeated()), (7, 0, 5));
    }

    #[test]
    fn finish_counts_missing_tail() {
        let mut t = SequenceTracker::starting_at(0);
        t.observe(0, 8);
        assert_eq!(t.finish(10), 8..10);
        assert_eq!(t.missed(), 2);
        assert_eq!(t.finish(5), 10..10);
    }

    #[test]
    fn huge_sequence_numbers_saturate() {
        let mut t = SequenceTracker::starting_at(u64::MAX - 2);
        let c = t.observe(u64::MAX - 2, 2);
        assert_eq!(c.fresh, u64::MAX - 2..u64::MAX);
    }

    #[test]
    fn tags_skip_zero_on_wrap() {
        let mut c = TagCounter::new();
        assert_eq!(c.next(), 1);
        let mut c = TagCounter { last: u16::MAX - 1 };
        assert_eq!((c.next(), c.next(), c.next()), (u16::MAX, 1, 2));
    }
}
