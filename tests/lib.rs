//! Black-box tests of the formation binaries; they live in `tests/` and share `tests/common`.
//! This crate has no library code of its own.
