//! A checkpoint's frame: the magic `TOPOSLAM`, a `u32` format version, a `u32` reserved
//! for flags, the payload's length as `u64`, the payload, and a 64-bit FNV-1a checksum of
//! the payload. Everything is little-endian.

use super::codec::corrupt;
use crate::error::{Error, Result};

pub const MAGIC: &[u8; 8] = b"TOPOSLAM";
/// The newest version: version 6 adds the face test (`min_face`) to version 5; only a
/// tracker with it on writes 6.
pub const VERSION: u32 = 6;
/// What a tracker with `heading` but without the face test writes: version 5's bytes
/// (version 5 adds the `heading` option to version 4).
pub const HEADING_VERSION: u32 = 5;
/// What a tracker with odometry or junction shape but without `heading` writes: version
/// 4's bytes, which older builds read too.
pub const GEOMETRY_VERSION: u32 = 4;
/// What a tracker without odometry and junction shape writes: version 3's bytes, which
/// older builds read too (version 4 adds only those options and their inputs).
pub const PLAIN_VERSION: u32 = 3;
/// The oldest version this build reads: version 2 lacks the map prior, bounded-mass pruning,
/// the outlier mixture and the nodes' arrival log-priors (read as the paper's BIC, off, off
/// and 0).
pub const OLDEST: u32 = 2;

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Frame a payload of the format a tracker without odometry and junction shape writes
/// ([`PLAIN_VERSION`]): header, payload, checksum. Public so that a fuzzer can reach the
/// payload checks behind the checksum.
pub fn seal(payload: Vec<u8>) -> Vec<u8> {
    seal_as(payload, PLAIN_VERSION)
}

/// Frame a payload of format `version` (see [`seal`]).
pub fn seal_as(payload: Vec<u8>, version: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 32);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    let sum = fnv1a(&payload);
    out.extend_from_slice(&payload);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// Check the frame and return the payload and its version.
pub(super) fn open(bytes: &[u8]) -> Result<(&[u8], u32)> {
    if bytes.len() < 24 || &bytes[..8] != MAGIC {
        return Err(corrupt("it does not start with the topo_slam magic bytes"));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version > VERSION {
        return Err(Error::invalid(
            "checkpoint",
            format!("has format version {version}, newer than this topo_slam reads ({VERSION}); upgrade topo_slam"),
        ));
    }
    if version < OLDEST {
        return Err(Error::invalid(
            "checkpoint",
            format!("has format version {version}, written by a development build before the first release; this topo_slam reads versions {OLDEST} to {VERSION}, so re-create the checkpoint"),
        ));
    }
    if bytes[12..16] != [0; 4] {
        return Err(corrupt("it sets flags this version does not know"));
    }
    let len = u64::from_le_bytes(bytes[16..24].try_into().expect("8 bytes"));
    let rest = &bytes[24..];
    if (rest.len() as u64) < len.saturating_add(8) {
        return Err(corrupt("it is truncated"));
    }
    if rest.len() as u64 > len + 8 {
        return Err(corrupt("it has trailing bytes"));
    }
    let (payload, sum) = rest.split_at(len as usize);
    if fnv1a(payload) != u64::from_le_bytes(sum.try_into().expect("8 bytes")) {
        return Err(corrupt("its checksum does not match (the file is damaged)"));
    }
    Ok((payload, version))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_detect_damage() {
        let sealed = seal_as(vec![1, 2, 3, 4], VERSION);
        assert_eq!(open(&sealed).unwrap(), (&[1u8, 2, 3, 4][..], VERSION));
        assert_eq!(open(&seal(vec![1])).unwrap().1, PLAIN_VERSION);
        for cut in 0..sealed.len() {
            assert!(open(&sealed[..cut]).is_err(), "truncated at {cut}");
        }
        for i in 0..sealed.len() {
            let mut bad = sealed.clone();
            bad[i] ^= 0x10;
            assert!(open(&bad).is_err(), "flipped byte {i}");
        }
        let mut newer = sealed.clone();
        newer[8] = VERSION as u8 + 1;
        let err = open(&newer).unwrap_err().to_string();
        assert!(err.contains("newer"), "{err}");
        let mut older = sealed.clone();
        older[8] = OLDEST as u8 - 1;
        let err = open(&older).unwrap_err().to_string();
        assert!(err.contains("re-create"), "{err}");
        let mut old = sealed.clone();
        old[8] = OLDEST as u8;
        assert_eq!(open(&old).unwrap().1, OLDEST);
    }
}
