//! The full planarity check on arbitrary rotation systems (valid or not): an error or a
//! genus, never a panic or a hang; a valid one's genus is at most its number of edges.

#![no_main]

mod bytes;

use bytes::Bytes;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let n = 1 + b.u8() as usize % 8;
    let degrees: Vec<usize> = (0..n).map(|_| b.u8() as usize % 6).collect();
    let slots: Vec<Vec<Option<(u32, u32)>>> = degrees
        .iter()
        .map(|&d| {
            (0..d)
                .map(|_| match b.u8() % 3 {
                    0 => None,
                    _ => Some((u32::from(b.u8() % 9), u32::from(b.u8() % 7))),
                })
                .collect()
        })
        .collect();
    if let Ok(g) = topo_slam_core::planarity::genus(&slots) {
        let edges = slots.iter().flatten().filter(|t| t.is_some()).count() / 2;
        assert!(g as usize <= edges);
    }
});
