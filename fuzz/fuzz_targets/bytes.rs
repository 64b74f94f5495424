//! Reading fuzzer bytes as values; running out gives zeros, so every input is a case.

pub struct Bytes<'a>(pub &'a [u8]);

impl Bytes<'_> {
    pub fn u8(&mut self) -> u8 {
        match self.0.split_first() {
            Some((&b, rest)) => {
                self.0 = rest;
                b
            }
            None => 0,
        }
    }
    pub fn u64(&mut self) -> u64 {
        (0..8).fold(0, |acc, _| acc << 8 | u64::from(self.u8()))
    }
    pub fn i64(&mut self) -> i64 {
        self.u64() as i64
    }
    /// A float that is usually ordinary but sometimes extreme (huge, tiny, NaN, infinite).
    pub fn f64(&mut self) -> f64 {
        match self.u8() % 8 {
            0 => f64::from_bits(self.u64()),
            1 => [0.0, -0.0, 1e-300, 1e300, f64::MAX, f64::MIN_POSITIVE][self.u8() as usize % 6],
            _ => f64::from(self.u8()) / 16.0 + f64::from(self.u8()) / 4096.0,
        }
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}
