//! Export throughput benchmark (filled by the export stage).
fn main() {}
