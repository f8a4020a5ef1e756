//! Integration tests across Lamina's crates live in `tests/tests/`; this library only
//! holds helpers they share.
