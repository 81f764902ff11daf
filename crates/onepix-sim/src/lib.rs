//! Simulated bench (pending).
