//! The `incline` command line.
fn main() {}
