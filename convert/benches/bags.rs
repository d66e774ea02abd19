//! Bag reading throughput through the embedded `rosbags` bridge.
#![allow(clippy::print_stdout)]

use std::path::Path;
use std::time::Instant;

fn main() {
    let bag = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ros1/pr2_joint_states_indexed.bag");
    let start = Instant::now();
    let mut rec = tracekit_convert::rosbag::open_recording(&bag).expect("bag opens");
    let topics: Vec<String> = rec
        .topics()
        .expect("topics")
        .into_iter()
        .map(|t| t.topic)
        .collect();
    let n = rec
        .messages(&topics)
        .expect("messages")
        .filter(|m| m.is_ok())
        .count();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "bridge: {n} messages in {secs:.3} s = {:.0} msg/s",
        n as f64 / secs
    );
}
