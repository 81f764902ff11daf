//! Orders in which the N² Walsh–Hadamard patterns of an N×N basis are acquired.
//!
//! Every ordering is a list of natural (Sylvester) indices `k = u·N + v` (see [`crate::pattern`]),
//! row function `u`, column function `v`. Subsampling keeps the first M entries, so an ordering's
//! quality is how much of a typical scene its prefixes capture.
//!
//! The 1-D *sequency* of natural Walsh function `h_u` (its number of sign changes over `0..N`) is
//! `s(u) = gray⁻¹(bitrev(u))`; every 2-D ordering here is defined on the pair `(s_row, s_col) =
//! (s(u), s(v))`, which is a bijection onto `0..N × 0..N`.
//!
//! - [`Ordering::Natural`]: `0, 1, …, N²−1`.
//! - [`Ordering::Sequency`]: ascending `s_row + s_col`; ties by ascending `max(s_row, s_col)`, then
//!   ascending `s_row`. Within one anti-diagonal this visits the most "square" frequencies first
//!   and walks outwards to the axes, alternating below/above the diagonal; the key is a total order
//!   (no remaining ties).
//! - [`Ordering::CakeCutting`] (Yu et al. 2019): ascending number of 4-connected constant ±1
//!   regions ("pieces") of the 2-D pattern, `(s_row + 1)·(s_col + 1)` for a separable pattern
//!   (each 1-D function with `s` sign changes has `s + 1` constant runs, and crossing any run
//!   boundary flips the sign). Ties by the [`Ordering::Sequency`] rank.
//! - [`Ordering::RussianDolls`] (Sun et al. 2017): nested shells. Shell `j` (`j = 0..=log2 N`) holds
//!   the patterns with `max(s_row, s_col)` in `[2^(j−1), 2^j)` (shell 0 is pattern 0 alone), so the
//!   first `4^j` patterns are exactly the Walsh functions constant on `(N/2^j)×(N/2^j)` blocks and
//!   a zero-filled reconstruction from them is the block-averaged `2^j×2^j` image. Within a shell,
//!   [`Ordering::Sequency`] rank.
//! - [`Ordering::Custom`]: a user permutation of `0..N²` or a prefix of one.
//!
//! All built-in orderings put pattern 0 (the all-on pattern, needed for the normalisation `I₀`)
//! first and are computed in O(N² log N) without building any pattern.

use std::fmt;
use std::sync::Arc;

/// Smallest allowed basis side length N.
pub const MIN_SIZE: usize = 2;
/// Largest allowed basis side length N.
pub const MAX_SIZE: usize = 2048;
/// The names [`Ordering::from_name`] accepts, in [`Ordering::name`] spelling.
pub const BUILT_IN_NAMES: [&str; 4] = ["natural", "sequency", "cake-cutting", "russian-dolls"];

/// Where a bad entry of a custom ordering sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntryLocation {
    /// 1-based line of a parsed text file.
    Line(usize),
    /// 0-based position in an in-memory index vector.
    Position(usize),
}

impl fmt::Display for EntryLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EntryLocation::Line(line) => write!(f, "line {line}"),
            EntryLocation::Position(position) => write!(f, "position {position}"),
        }
    }
}

/// Error building or parsing an ordering.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OrderingError {
    /// The basis side length is not a power of two in `2..=2048`.
    #[error("ordering size {size} is not allowed: the size must be a power of two in 2..=2048")]
    InvalidSize {
        /// The rejected side length.
        size: usize,
    },
    /// The sampling ratio is outside `(0, 1]`.
    #[error("sampling ratio {ratio} is out of range: the ratio must be in (0, 1]")]
    InvalidRatio {
        /// The rejected ratio.
        ratio: f64,
    },
    /// Not one of the built-in ordering names.
    #[error(
        "unknown ordering name {name:?}: allowed names are natural, sequency, cake-cutting, russian-dolls"
    )]
    UnknownName {
        /// The rejected name.
        name: String,
    },
    /// A token of a custom ordering file is not a non-negative integer.
    #[error(
        "custom ordering {at}: {token:?} is not a pattern index (allowed: integers 0..={max})"
    )]
    NotAnIndex {
        /// Where the token is.
        at: EntryLocation,
        /// The token as written.
        token: String,
        /// Largest allowed index, N² − 1.
        max: u64,
    },
    /// A custom ordering entry is `≥ N²`.
    #[error(
        "custom ordering {at}: pattern index {value} is out of range (allowed: 0..={max} for a {size}×{size} basis)"
    )]
    IndexOutOfRange {
        /// Where the entry is.
        at: EntryLocation,
        /// The entry.
        value: u64,
        /// Largest allowed index, N² − 1.
        max: u64,
        /// Basis side length N.
        size: usize,
    },
    /// A custom ordering lists an index twice.
    #[error(
        "custom ordering {at}: pattern index {value} appears twice (first at {first}); entries must be distinct indices in 0..={max}"
    )]
    DuplicateIndex {
        /// Where the repeat is.
        at: EntryLocation,
        /// The repeated index.
        value: u64,
        /// Where it first appeared.
        first: EntryLocation,
        /// Largest allowed index, N² − 1.
        max: u64,
    },
    /// A custom ordering has no entries.
    #[error("custom ordering has no entries: it must list 1..={count} distinct pattern indices")]
    Empty {
        /// N², the most entries allowed.
        count: usize,
    },
}

/// An acquisition order of the N² patterns of an N×N Walsh–Hadamard basis.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ordering {
    /// Natural (Sylvester) order `0..N²`.
    Natural,
    /// 2-D sequency order (ascending combined sequency, see the module doc for ties).
    Sequency,
    /// Cake-cutting order (ascending number of connected pieces, ties by sequency rank).
    CakeCutting,
    /// Russian-dolls order (nested block-constant shells, each in sequency rank).
    RussianDolls,
    /// A user-supplied permutation of natural indices, or a prefix of one.
    Custom(Arc<Vec<u32>>),
}

impl Ordering {
    /// The four built-in orderings, in [`BUILT_IN_NAMES`] order.
    pub const BUILT_IN: [Ordering; 4] = [
        Ordering::Natural,
        Ordering::Sequency,
        Ordering::CakeCutting,
        Ordering::RussianDolls,
    ];

    /// Stable name: "natural", "sequency", "cake-cutting", "russian-dolls" or "custom".
    pub fn name(&self) -> &str {
        match self {
            Ordering::Natural => "natural",
            Ordering::Sequency => "sequency",
            Ordering::CakeCutting => "cake-cutting",
            Ordering::RussianDolls => "russian-dolls",
            Ordering::Custom(_) => "custom",
        }
    }

    /// The built-in ordering called `name` (exact, lower-case spelling of [`Ordering::name`]).
    pub fn from_name(name: &str) -> Result<Ordering, OrderingError> {
        Ordering::BUILT_IN
            .into_iter()
            .find(|o| o.name() == name)
            .ok_or_else(|| OrderingError::UnknownName {
                name: name.to_owned(),
            })
    }

    /// Parse a custom ordering file for an `n`×`n` basis.
    ///
    /// The text lists natural indices separated by whitespace, commas or newlines (empty fields
    /// between commas are skipped); `#` starts a comment to the end of the line. The indices must
    /// be distinct and in `0..n²`: a full permutation, or a prefix of one (a partial acquisition).
    /// The error names the first bad entry (line, value, allowed range).
    pub fn parse_permutation(text: &str, n: usize) -> Result<Ordering, OrderingError> {
        check_size(n)?;
        let count = n * n;
        let max = count as u64 - 1;
        let mut seen = BitSet::new(count);
        let mut indices = Vec::new();
        for (line, token) in tokens(text) {
            let at = EntryLocation::Line(line);
            let value: u64 = token.parse().map_err(|_| OrderingError::NotAnIndex {
                at,
                token: token.to_owned(),
                max,
            })?;
            if value > max {
                return Err(OrderingError::IndexOutOfRange {
                    at,
                    value,
                    max,
                    size: n,
                });
            }
            if !seen.insert(value as usize) {
                // Error path only: rescan for the first occurrence rather than storing a line per index.
                let first = tokens(text)
                    .find(|(_, t)| t.parse::<u64>().ok() == Some(value))
                    .map_or(at, |(l, _)| EntryLocation::Line(l));
                return Err(OrderingError::DuplicateIndex {
                    at,
                    value,
                    first,
                    max,
                });
            }
            indices.push(value as u32);
        }
        if indices.is_empty() {
            return Err(OrderingError::Empty { count });
        }
        Ok(Ordering::Custom(Arc::new(indices)))
    }

    /// Natural indices of the patterns in acquisition order: all N² for the built-ins, the stored
    /// (checked) vector for [`Ordering::Custom`].
    pub fn indices(&self, n: usize) -> Result<Vec<u32>, OrderingError> {
        let bits = check_size(n)?;
        Ok(match self {
            Ordering::Natural => (0..(n * n) as u32).collect(),
            Ordering::Sequency => sequency_order(n, bits),
            Ordering::CakeCutting => cake_cutting_order(n, bits),
            Ordering::RussianDolls => russian_dolls_order(n, bits),
            Ordering::Custom(indices) => {
                check_prefix(indices, n)?;
                indices.as_ref().clone()
            }
        })
    }
}

/// `Ok(log2 n)` if `n` is a power of two in `2..=2048`.
pub fn check_size(n: usize) -> Result<u32, OrderingError> {
    if n.is_power_of_two() && (MIN_SIZE..=MAX_SIZE).contains(&n) {
        Ok(n.trailing_zeros())
    } else {
        Err(OrderingError::InvalidSize { size: n })
    }
}

/// Number of patterns M = ⌈ratio·n²⌉ to acquire for sampling `ratio` in (0, 1]; always in `1..=n²`.
///
/// n² is a power of two, so `ratio·n²` is exact and a ratio that is a multiple of 1/n² gives
/// exactly that many patterns.
pub fn pattern_count(n: usize, ratio: f64) -> Result<usize, OrderingError> {
    check_size(n)?;
    // Written so that NaN fails too.
    if !(ratio > 0.0 && ratio <= 1.0) {
        return Err(OrderingError::InvalidRatio { ratio });
    }
    let count = n * n;
    let m = (ratio * count as f64).ceil() as usize;
    Ok(m.clamp(1, count))
}

/// Check `indices` are distinct, in `0..n²` and non-empty (`n` already validated).
fn check_prefix(indices: &[u32], n: usize) -> Result<(), OrderingError> {
    let count = n * n;
    let max = count as u64 - 1;
    if indices.is_empty() {
        return Err(OrderingError::Empty { count });
    }
    let mut seen = BitSet::new(count);
    for (position, &value) in indices.iter().enumerate() {
        let at = EntryLocation::Position(position);
        if value as usize >= count {
            return Err(OrderingError::IndexOutOfRange {
                at,
                value: value.into(),
                max,
                size: n,
            });
        }
        if !seen.insert(value as usize) {
            let first = indices.iter().position(|&v| v == value).unwrap_or(position);
            return Err(OrderingError::DuplicateIndex {
                at,
                value: value.into(),
                first: EntryLocation::Position(first),
                max,
            });
        }
    }
    Ok(())
}

/// `(1-based line, token)` for every index token of a custom ordering file.
fn tokens(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().flat_map(|(i, line)| {
        let content = line.split('#').next().unwrap_or("");
        content
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|t| !t.is_empty())
            .map(move |t| (i + 1, t))
    })
}

/// A fixed-size bit set (N² bits: 512 KiB at N = 2048, where a `Vec<bool>` would be 4 MiB).
struct BitSet {
    words: Vec<u64>,
}

impl BitSet {
    fn new(bits: usize) -> Self {
        Self {
            words: vec![0; bits.div_ceil(64)],
        }
    }

    /// Set bit `i`; `false` if it was already set.
    fn insert(&mut self, i: usize) -> bool {
        let (word, bit) = (i / 64, 1u64 << (i % 64));
        let fresh = self.words[word] & bit == 0;
        self.words[word] |= bit;
        fresh
    }
}

/// Reverse the low `bits` bits of `x`.
fn bit_reverse(x: usize, bits: u32) -> usize {
    if bits == 0 {
        0
    } else {
        x.reverse_bits() >> (usize::BITS - bits)
    }
}

/// Inverse of the binary-reflected Gray code `g = b ^ (b >> 1)`.
fn gray_to_binary(gray: usize) -> usize {
    let mut b = gray;
    let mut shift = 1;
    while shift < usize::BITS {
        b ^= b >> shift;
        shift <<= 1;
    }
    b
}

/// Sequency (number of sign changes) of natural 1-D Walsh function `u` of length `2^bits`.
fn sequency_of(u: usize, bits: u32) -> usize {
    gray_to_binary(bit_reverse(u, bits))
}

/// Sequency (number of sign changes over `0..n`) of natural 1-D Walsh function `h_u`, `u < n`.
///
/// # Panics
/// Panics if `n` is not a power of two or `u ≥ n` (programmer error).
pub fn sequency(u: usize, n: usize) -> usize {
    assert!(
        n.is_power_of_two() && u < n,
        "Walsh function {u} of length {n}"
    );
    sequency_of(u, n.trailing_zeros())
}

/// Number of 4-connected constant ±1 regions of natural 2-D pattern `k` on `n`×`n`, the
/// cake-cutting key: `(s(u) + 1)·(s(v) + 1)` for `k = u·n + v`.
///
/// # Panics
/// Panics if `n` is not a power of two or `k ≥ n²` (programmer error).
pub fn piece_count(k: usize, n: usize) -> usize {
    assert!(n.is_power_of_two() && k < n * n, "pattern {k} of {n}×{n}");
    let bits = n.trailing_zeros();
    (sequency_of(k / n, bits) + 1) * (sequency_of(k % n, bits) + 1)
}

/// Natural index of the 1-D Walsh function of length `2^bits` with sequency `s`.
fn natural_of_sequency(s: usize, bits: u32) -> usize {
    bit_reverse(s ^ (s >> 1), bits)
}

/// Natural index → sequency table for one axis.
fn natural_table(n: usize, bits: u32) -> Vec<u32> {
    (0..n)
        .map(|s| natural_of_sequency(s, bits) as u32)
        .collect()
}

/// Sequency order generated directly, anti-diagonal by anti-diagonal (no sort).
fn sequency_order(n: usize, bits: u32) -> Vec<u32> {
    let natural = natural_table(n, bits);
    let pattern = |s_row: usize, s_col: usize| natural[s_row] * n as u32 + natural[s_col];
    let mut order = Vec::with_capacity(n * n);
    for sum in 0..=2 * (n - 1) {
        // max(s_row, s_col) = m ascending; for each m the pair below the diagonal (smaller s_row) first.
        for m in sum.div_ceil(2)..=sum.min(n - 1) {
            let other = sum - m;
            order.push(pattern(other, m));
            if other != m {
                order.push(pattern(m, other));
            }
        }
    }
    order
}

/// Bits of one sequency in the packed sort keys (N ≤ 2048 = 2^11).
const S_BITS: u32 = 11;

/// Sort all `(s_row, s_col)` pairs by `key(s_row, s_col)` (which must fit in 64 − 22 bits and,
/// together with `s_row` then `s_col`, decides every tie) and map them to natural indices.
fn sorted_by_key(n: usize, bits: u32, key: impl Fn(u64, u64) -> u64) -> Vec<u32> {
    let mut packed = Vec::with_capacity(n * n);
    for s_row in 0..n as u64 {
        for s_col in 0..n as u64 {
            packed.push(key(s_row, s_col) << (2 * S_BITS) | s_row << S_BITS | s_col);
        }
    }
    packed.sort_unstable();
    let natural = natural_table(n, bits);
    let mask = (1u64 << S_BITS) - 1;
    packed
        .into_iter()
        .map(|p| {
            let (s_row, s_col) = ((p >> S_BITS & mask) as usize, (p & mask) as usize);
            natural[s_row] * n as u32 + natural[s_col]
        })
        .collect()
}

/// The sequency-rank key without its final `s_row` tie-break (that comes from the packed low bits).
fn sequency_key(s_row: u64, s_col: u64) -> u64 {
    (s_row + s_col) << S_BITS | s_row.max(s_col)
}

fn cake_cutting_order(n: usize, bits: u32) -> Vec<u32> {
    // Pieces (≤ 2^22) and the sum s_row + s_col fix {s_row, s_col} up to a swap, so max() is
    // redundant in the key: pieces (23 bits) · sum (12 bits) fit in the 42 key bits.
    sorted_by_key(n, bits, |s_row, s_col| {
        ((s_row + 1) * (s_col + 1)) << (S_BITS + 1) | (s_row + s_col)
    })
}

fn russian_dolls_order(n: usize, bits: u32) -> Vec<u32> {
    sorted_by_key(n, bits, |s_row, s_col| {
        // Shell j: the bit length of max(s_row, s_col), i.e. the smallest j with max < 2^j.
        let shell = u64::from(u64::BITS - s_row.max(s_col).leading_zeros());
        shell << (2 * S_BITS + 1) | sequency_key(s_row, s_col)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pattern::{walsh_pattern, walsh_sign};
    use rand::{Rng, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn assert_permutation(order: &[u32], n: usize, what: &str) {
        assert_eq!(order.len(), n * n, "{what} n={n}: length");
        let mut seen = BitSet::new(n * n);
        for &k in order {
            assert!((k as usize) < n * n, "{what} n={n}: {k} out of range");
            assert!(seen.insert(k as usize), "{what} n={n}: {k} repeated");
        }
    }

    fn sizes(up_to: usize) -> impl Iterator<Item = usize> {
        (1..=up_to.trailing_zeros()).map(|b| 1usize << b)
    }

    #[test]
    fn built_ins_are_permutations_with_pattern_zero_first() {
        for n in sizes(1024) {
            for ordering in Ordering::BUILT_IN {
                let order = ordering.indices(n).unwrap();
                assert_permutation(&order, n, ordering.name());
                assert_eq!(order[0], 0, "{} n={n}", ordering.name());
            }
        }
    }

    #[test]
    fn largest_size_works() {
        for ordering in Ordering::BUILT_IN {
            let order = ordering.indices(2048).unwrap();
            assert_permutation(&order, 2048, ordering.name());
            assert_eq!(order[0], 0);
        }
    }

    #[test]
    fn natural_is_identity() {
        for n in sizes(256) {
            let order = Ordering::Natural.indices(n).unwrap();
            assert!(order.iter().enumerate().all(|(i, &k)| i == k as usize));
        }
    }

    #[test]
    fn sequency_matches_counted_sign_changes() {
        for n in sizes(64) {
            let bits = n.trailing_zeros();
            for u in 0..n {
                let h: Vec<i8> = (0..n).map(|i| walsh_sign(u, i)).collect();
                let changes = h.windows(2).filter(|w| w[0] != w[1]).count();
                assert_eq!(sequency_of(u, bits), changes, "n={n} u={u}");
                assert_eq!(sequency(u, n), changes);
                assert_eq!(natural_of_sequency(changes, bits), u);
            }
        }
    }

    #[test]
    fn sequency_order_nondecreasing_and_tie_broken_as_documented() {
        for n in sizes(256) {
            let bits = n.trailing_zeros();
            let order = Ordering::Sequency.indices(n).unwrap();
            let keys: Vec<(usize, usize, usize)> = order
                .iter()
                .map(|&k| {
                    let (r, c) = (
                        sequency_of(k as usize / n, bits),
                        sequency_of(k as usize % n, bits),
                    );
                    (r + c, r.max(c), r)
                })
                .collect();
            // Strictly increasing full key: combined sequency nondecreasing, ties as documented.
            assert!(keys.windows(2).all(|w| w[0] < w[1]), "n={n}");
        }
        // n = 4, by hand: (s_row, s_col) = (0,0) (0,1) (1,0) (1,1) (0,2) (2,0) (1,2) (2,1) (0,3) …
        let n = 4;
        let order = Ordering::Sequency.indices(n).unwrap();
        let pairs: Vec<(usize, usize)> = order
            .iter()
            .map(|&k| {
                (
                    sequency_of(k as usize / n, 2),
                    sequency_of(k as usize % n, 2),
                )
            })
            .collect();
        assert_eq!(
            pairs[..9],
            [
                (0, 0),
                (0, 1),
                (1, 0),
                (1, 1),
                (0, 2),
                (2, 0),
                (1, 2),
                (2, 1),
                (0, 3)
            ]
        );
    }

    /// 4-connected regions of equal sign, by flood fill.
    fn flood_fill_regions(h: &[i8], n: usize) -> usize {
        let mut label = vec![false; n * n];
        let mut regions = 0;
        let mut stack = Vec::new();
        for start in 0..n * n {
            if label[start] {
                continue;
            }
            regions += 1;
            label[start] = true;
            stack.push(start);
            while let Some(p) = stack.pop() {
                let (i, j) = (p / n, p % n);
                let mut visit = |q: usize| {
                    if !label[q] && h[q] == h[p] {
                        label[q] = true;
                        stack.push(q);
                    }
                };
                if i > 0 {
                    visit(p - n);
                }
                if i + 1 < n {
                    visit(p + n);
                }
                if j > 0 {
                    visit(p - 1);
                }
                if j + 1 < n {
                    visit(p + 1);
                }
            }
        }
        regions
    }

    #[test]
    fn cake_cutting_piece_count_matches_flood_fill() {
        for n in [8usize, 16] {
            for k in 0..n * n {
                let regions = flood_fill_regions(&walsh_pattern(n, k), n);
                assert_eq!(piece_count(k, n), regions, "n={n} k={k}");
            }
        }
    }

    #[test]
    fn cake_cutting_pieces_nondecreasing_ties_by_sequency_rank() {
        for n in sizes(256) {
            let sequency = Ordering::Sequency.indices(n).unwrap();
            let mut rank = vec![0usize; n * n];
            for (r, &k) in sequency.iter().enumerate() {
                rank[k as usize] = r;
            }
            let order = Ordering::CakeCutting.indices(n).unwrap();
            for w in order.windows(2) {
                let (a, b) = (w[0] as usize, w[1] as usize);
                let (pa, pb) = (piece_count(a, n), piece_count(b, n));
                assert!(
                    pa < pb || (pa == pb && rank[a] < rank[b]),
                    "n={n} {a} then {b}"
                );
            }
        }
    }

    #[test]
    fn russian_dolls_prefixes_are_block_constant_functions() {
        for n in sizes(256) {
            let bits = n.trailing_zeros();
            let order = Ordering::RussianDolls.indices(n).unwrap();
            for j in 0..=bits {
                let m = 1usize << (2 * j);
                let block = n >> j;
                let mut prefix: Vec<u32> = order[..m].to_vec();
                prefix.sort_unstable();
                let mut expected: Vec<u32> = (0..n * n)
                    .filter(|k| (k / n) % block == 0 && (k % n) % block == 0)
                    .map(|k| k as u32)
                    .collect();
                expected.sort_unstable();
                assert_eq!(prefix, expected, "n={n} j={j}");
                // Each new shell in sequency rank.
                let start = if j == 0 { 0 } else { 1usize << (2 * (j - 1)) };
                let keys: Vec<(usize, usize, usize)> = order[start..m]
                    .iter()
                    .map(|&k| {
                        let (r, c) = (
                            sequency_of(k as usize / n, bits),
                            sequency_of(k as usize % n, bits),
                        );
                        (r + c, r.max(c), r)
                    })
                    .collect();
                assert!(keys.windows(2).all(|w| w[0] < w[1]), "n={n} shell {j}");
            }
        }
    }

    #[test]
    fn names_round_trip_and_unknown_lists_allowed() {
        for (ordering, name) in Ordering::BUILT_IN.iter().zip(BUILT_IN_NAMES) {
            assert_eq!(ordering.name(), name);
            assert_eq!(Ordering::from_name(name).unwrap(), *ordering);
        }
        assert_eq!(Ordering::Custom(Arc::new(vec![0])).name(), "custom");
        let err = Ordering::from_name("zigzag").unwrap_err();
        assert_eq!(
            err,
            OrderingError::UnknownName {
                name: "zigzag".into()
            }
        );
        let text = err.to_string();
        for name in BUILT_IN_NAMES {
            assert!(text.contains(name), "{text}");
        }
        assert!(Ordering::from_name("custom").is_err());
    }

    #[test]
    fn size_validation() {
        for bad in [0usize, 1, 3, 6, 4096] {
            assert_eq!(
                Ordering::Sequency.indices(bad).unwrap_err(),
                OrderingError::InvalidSize { size: bad }
            );
            assert!(Ordering::parse_permutation("0", bad).is_err());
            assert!(pattern_count(bad, 0.5).is_err());
        }
        let text = OrderingError::InvalidSize { size: 1 }.to_string();
        assert!(
            text.contains("size 1") && text.contains("2..=2048"),
            "{text}"
        );
    }

    #[test]
    fn pattern_count_rounds_up_and_validates_ratio() {
        assert_eq!(pattern_count(64, 1.0).unwrap(), 4096);
        assert_eq!(pattern_count(64, 0.25).unwrap(), 1024);
        assert_eq!(pattern_count(64, 0.1).unwrap(), 410); // 409.6 → 410
        assert_eq!(pattern_count(2, 1e-12).unwrap(), 1);
        assert_eq!(pattern_count(2048, 1.0 / 4_194_304.0).unwrap(), 1);
        for bad in [0.0, -0.1, 1.0000001, f64::NAN, f64::INFINITY] {
            assert!(
                matches!(
                    pattern_count(8, bad),
                    Err(OrderingError::InvalidRatio { .. })
                ),
                "{bad}"
            );
        }
        assert!(OrderingError::InvalidRatio { ratio: 2.0 }
            .to_string()
            .contains("(0, 1]"));
    }

    #[test]
    fn parse_permutation_accepts_separators_comments_and_prefixes() {
        let text = "# my order\n0, 3\n2 1   # trailing comment\n\n";
        let ordering = Ordering::parse_permutation(text, 2).unwrap();
        assert_eq!(ordering, Ordering::Custom(Arc::new(vec![0, 3, 2, 1])));
        assert_eq!(ordering.indices(2).unwrap(), vec![0, 3, 2, 1]);
        let prefix = Ordering::parse_permutation("0,,5\t7", 4).unwrap();
        assert_eq!(prefix.indices(4).unwrap(), vec![0, 5, 7]);
        // A shuffled full permutation round-trips.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let mut perm: Vec<u32> = (0..1024).collect();
        for i in (1..perm.len()).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let text: String = perm.iter().map(|k| format!("{k}\n")).collect();
        assert_eq!(
            Ordering::parse_permutation(&text, 32)
                .unwrap()
                .indices(32)
                .unwrap(),
            perm
        );
    }

    #[test]
    fn parse_permutation_names_first_bad_entry() {
        let err = Ordering::parse_permutation("0 1\n2 x3\n99", 4).unwrap_err();
        assert_eq!(
            err,
            OrderingError::NotAnIndex {
                at: EntryLocation::Line(2),
                token: "x3".into(),
                max: 15
            }
        );
        assert!(err.to_string().contains("line 2") && err.to_string().contains("0..=15"));

        let err = Ordering::parse_permutation("0 1\n2\n16 -1", 4).unwrap_err();
        assert_eq!(
            err,
            OrderingError::IndexOutOfRange {
                at: EntryLocation::Line(3),
                value: 16,
                max: 15,
                size: 4
            }
        );
        assert!(err.to_string().contains("16") && err.to_string().contains("line 3"));

        let err = Ordering::parse_permutation("-1", 4).unwrap_err();
        assert!(matches!(err, OrderingError::NotAnIndex { .. }));

        let err = Ordering::parse_permutation("0\n5 1\n\n5", 4).unwrap_err();
        assert_eq!(
            err,
            OrderingError::DuplicateIndex {
                at: EntryLocation::Line(4),
                value: 5,
                first: EntryLocation::Line(2),
                max: 15
            }
        );

        assert_eq!(
            Ordering::parse_permutation("# nothing\n  \n", 4).unwrap_err(),
            OrderingError::Empty { count: 16 }
        );
    }

    #[test]
    fn custom_indices_are_checked_against_n() {
        let custom = Ordering::Custom(Arc::new(vec![0, 1, 2, 3]));
        assert_eq!(custom.indices(2).unwrap(), vec![0, 1, 2, 3]);
        assert_eq!(custom.indices(4).unwrap(), vec![0, 1, 2, 3]); // a prefix for 4×4
        let too_big = Ordering::Custom(Arc::new(vec![0, 4]));
        assert_eq!(
            too_big.indices(2).unwrap_err(),
            OrderingError::IndexOutOfRange {
                at: EntryLocation::Position(1),
                value: 4,
                max: 3,
                size: 2
            }
        );
        let repeated = Ordering::Custom(Arc::new(vec![2, 0, 2]));
        assert_eq!(
            repeated.indices(2).unwrap_err(),
            OrderingError::DuplicateIndex {
                at: EntryLocation::Position(2),
                value: 2,
                first: EntryLocation::Position(0),
                max: 3
            }
        );
        assert_eq!(
            Ordering::Custom(Arc::new(vec![])).indices(2).unwrap_err(),
            OrderingError::Empty { count: 4 }
        );
    }
}
