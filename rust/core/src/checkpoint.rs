//! The checkpoint format: a whole tracker (options, step count, the hypothesis tree and its
//! leaves) as bytes, so that loading and stepping on gives exactly what never stopping
//! would have. Documented in `docs/checkpoint-format.md`.
//!
//! Layout: the magic `TOPOSLAM`, a `u32` format version, a `u32` reserved for flags, the
//! payload's length as `u64`, the payload, and a 64-bit FNV-1a checksum of the payload.
//! Everything is little-endian.

use crate::error::{Error, Result};

pub const MAGIC: &[u8; 8] = b"TOPOSLAM";
pub const VERSION: u32 = 2;

/// Appends values to a payload.
#[derive(Default)]
pub(crate) struct Encoder {
    pub bytes: Vec<u8>,
}

impl Encoder {
    pub fn u8(&mut self, v: u8) {
        self.bytes.push(v);
    }
    pub fn u32(&mut self, v: u32) {
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.bytes.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    pub fn f64s(&mut self, vs: &[f64]) {
        vs.iter().for_each(|&v| self.f64(v));
    }
}

/// Reads values back, failing (never panicking) on a short payload.
pub(crate) struct Decoder<'a> {
    bytes: &'a [u8],
}

fn corrupt(what: impl Into<String>) -> Error {
    Error::invalid(
        "checkpoint",
        format!("is not a valid topo_slam checkpoint: {}", what.into()),
    )
}

impl<'a> Decoder<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Decoder { bytes }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if self.bytes.len() < n {
            return Err(corrupt("it ends early"));
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }
    pub fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    pub fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    pub fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    pub fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_bits(self.u64()?))
    }
    /// `n` floats, refusing a count the payload cannot hold before allocating.
    pub fn f64s(&mut self, n: usize) -> Result<Vec<f64>> {
        if n > self.bytes.len() / 8 {
            return Err(corrupt("a length is larger than the file"));
        }
        (0..n).map(|_| self.f64()).collect()
    }
    /// A count of items of at least `item_bytes` each, checked against what is left.
    pub fn count(&mut self, item_bytes: usize) -> Result<usize> {
        let n = self.u32()? as usize;
        if n.saturating_mul(item_bytes) > self.bytes.len() {
            return Err(corrupt("a length is larger than the file"));
        }
        Ok(n)
    }
    pub fn finish(&self) -> Result<()> {
        if self.bytes.is_empty() {
            Ok(())
        } else {
            Err(corrupt("it has trailing bytes"))
        }
    }
    pub fn fail(&self, what: &str) -> Error {
        corrupt(what)
    }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Frame a payload: header, payload, checksum. Public so that a fuzzer can reach the
/// payload checks behind the checksum.
pub fn seal(payload: Vec<u8>) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 32);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    let sum = fnv1a(&payload);
    out.extend_from_slice(&payload);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// Check the frame and return the payload.
pub(crate) fn open(bytes: &[u8]) -> Result<&[u8]> {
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
    if version < VERSION {
        return Err(Error::invalid(
            "checkpoint",
            format!("has format version {version}, written by a development build before the first release; this topo_slam reads version {VERSION} only, so re-create the checkpoint"),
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
    Ok(payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_detect_damage() {
        let sealed = seal(vec![1, 2, 3, 4]);
        assert_eq!(open(&sealed).unwrap(), &[1, 2, 3, 4]);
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
        older[8] = VERSION as u8 - 1;
        let err = open(&older).unwrap_err().to_string();
        assert!(err.contains("re-create"), "{err}");
    }
}
