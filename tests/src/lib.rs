//! Integration tests across Lamina's crates live in `tests/tests/`; this library holds
//! what they share: statistics helpers and an independent analog random walk of the
//! layered model (the oracle the estimators are checked against).

pub mod oracle;
pub mod stats;
