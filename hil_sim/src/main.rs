//! `tactile-sim`.
fn main() {}
