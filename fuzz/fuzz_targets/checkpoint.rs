//! Loading arbitrary payloads, framed with a valid checksum so that the payload checks are
//! what is tested: an error or a tracker, never a panic or a hang; a tracker that loads
//! saves to bytes that load again, and steps on.

#![no_main]

use libfuzzer_sys::fuzz_target;
use topo_slam_core::{checkpoint, Tracker};

fuzz_target!(|data: &[u8]| {
    if let Ok(mut t) = Tracker::from_bytes(&checkpoint::seal(data.to_vec()), 1) {
        let again = Tracker::from_bytes(&t.to_bytes(), 1).expect("a saved tracker loads");
        assert_eq!(again.k(), t.k());
        let d_e = t.edge_dim().unwrap_or(1);
        let _ = t.step(1, 3, &vec![1.0; d_e], &vec![1.0; t.vertex_dim()]);
    }
});
