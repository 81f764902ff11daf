//! Orders in which Walsh–Hadamard patterns are acquired. (API contract; implementation pending.)

use std::sync::Arc;

/// Error building or parsing an ordering.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OrderingError {
    /// Placeholder.
    #[error("{0}")]
    Invalid(String),
}

/// An acquisition order of the N² patterns of an N×N Walsh–Hadamard basis.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ordering {
    /// Natural (Sylvester) order.
    Natural,
    /// 2-D sequency order.
    Sequency,
    /// Cake-cutting order.
    CakeCutting,
    /// Russian-dolls order.
    RussianDolls,
    /// A user-supplied permutation of natural indices.
    Custom(Arc<Vec<u32>>),
}

impl Ordering {
    /// Natural indices of all N² patterns in acquisition order.
    pub fn indices(&self, n: usize) -> Result<Vec<u32>, OrderingError> {
        let _ = n;
        unimplemented!("ordering pending")
    }
}
