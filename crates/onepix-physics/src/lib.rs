//! Photodiode physics (pending).
