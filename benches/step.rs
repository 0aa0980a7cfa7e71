//! Step-cost benchmarks (filled in with the control laws).
fn main() {}
