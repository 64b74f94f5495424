//! Measurement noise `R` (MODEL.md section 2) and the Mahalanobis distance of section 4.2.

use crate::error::{Error, Result};

/// Covariance of a measurement's additive Gaussian noise, kept as what the hot path needs:
/// the precision `R^-1` (or `1 / sigma^2` when isotropic), so `d^2` costs no solve.
#[derive(Debug, Clone, PartialEq)]
pub enum Noise {
    /// `sigma^2 * I` of whatever dimension the measurements have.
    Isotropic { variance: f64 },
    /// A full symmetric positive definite matrix of a fixed dimension.
    Full {
        dim: usize,
        covariance: Vec<f64>,
        precision: Vec<f64>,
        /// `log det R`.
        log_det: f64,
    },
}

impl Noise {
    /// A scalar variance: `sigma^2 * I`.
    pub fn isotropic(name: &'static str, variance: f64) -> Result<Self> {
        if !variance.is_finite() || variance <= 0.0 {
            return Err(Error::invalid(
                name,
                format!("a scalar noise is a variance and must be finite and > 0, got {variance}"),
            ));
        }
        Ok(Noise::Isotropic { variance })
    }

    /// A diagonal given as its entries (the per-component variances).
    pub fn diagonal(name: &'static str, variances: &[f64]) -> Result<Self> {
        let dim = variances.len();
        let mut m = vec![0.0; dim * dim];
        for (i, &var) in variances.iter().enumerate() {
            m[i * dim + i] = var;
        }
        Self::matrix(name, dim, &m)
    }

    /// A full covariance matrix, row-major `dim x dim`; must be symmetric positive definite.
    pub fn matrix(name: &'static str, dim: usize, m: &[f64]) -> Result<Self> {
        if dim == 0 {
            return Err(Error::invalid(name, "noise must have dimension >= 1"));
        }
        if m.len() != dim * dim {
            return Err(Error::invalid(
                name,
                format!(
                    "a {dim}x{dim} matrix needs {} entries, got {}",
                    dim * dim,
                    m.len()
                ),
            ));
        }
        if let Some(bad) = m.iter().find(|x| !x.is_finite()) {
            return Err(Error::invalid(
                name,
                format!("noise entries must be finite, got {bad}"),
            ));
        }
        let scale = m.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        for i in 0..dim {
            for j in 0..i {
                let (a, b) = (m[i * dim + j], m[j * dim + i]);
                // Exact symmetry is too strict for matrices that went through arithmetic.
                if (a - b).abs() > 1e-12 * scale {
                    return Err(Error::invalid(
                        name,
                        format!("noise matrix must be symmetric, but entry [{i},{j}] = {a} and [{j},{i}] = {b}; pass (R + R.T) / 2"),
                    ));
                }
            }
        }
        let sym: Vec<f64> = (0..dim * dim)
            .map(|ij| {
                let (i, j) = (ij / dim, ij % dim);
                // Halves first: the sum of two entries near f64::MAX would overflow.
                0.5 * m[i * dim + j] + 0.5 * m[j * dim + i]
            })
            .collect();
        let chol = cholesky(dim, &sym).ok_or_else(|| {
            Error::invalid(
                name,
                "noise matrix must be positive definite (its Cholesky factorisation failed); every variance must be > 0",
            )
        })?;
        let precision = inverse_from_cholesky(dim, &chol);
        if precision.iter().any(|x| !x.is_finite()) {
            return Err(Error::invalid(
                name,
                "noise matrix is too close to singular to invert",
            ));
        }
        let log_det = (0..dim).map(|i| 2.0 * chol[i * dim + i].ln()).sum();
        Ok(Noise::Full {
            dim,
            covariance: sym,
            precision,
            log_det,
        })
    }

    /// The dimension this noise fixes, if any (an isotropic noise fits every dimension).
    pub fn dim(&self) -> Option<usize> {
        match self {
            Noise::Isotropic { .. } => None,
            Noise::Full { dim, .. } => Some(*dim),
        }
    }

    /// `log det R` for measurements of `dim` components.
    pub fn log_det(&self, dim: usize) -> f64 {
        match self {
            Noise::Isotropic { variance } => dim as f64 * variance.ln(),
            Noise::Full { log_det, .. } => *log_det,
        }
    }

    /// `R` as a row-major `dim x dim` matrix.
    pub fn covariance(&self, dim: usize) -> Vec<f64> {
        match self {
            Noise::Isotropic { variance } => (0..dim * dim)
                .map(|ij| if ij / dim == ij % dim { *variance } else { 0.0 })
                .collect(),
            Noise::Full { covariance, .. } => covariance.clone(),
        }
    }

    /// `d^2 = r^T C^-1 r` with `C = (1 + 1/M) R`, `r = z - mu` (MODEL.md section 4.2).
    /// Overflow saturates to infinity so that the gate and the likelihood stay ordered.
    #[inline]
    pub fn d2(&self, z: &[f64], mu: &[f64], count: u32) -> f64 {
        let m = f64::from(count);
        let d2 = self.quadratic(z, mu) * m / (m + 1.0);
        if d2.is_nan() {
            f64::INFINITY
        } else {
            d2
        }
    }

    /// `r^T R^-1 r`, `r = z - mu`.
    #[inline]
    pub fn quadratic(&self, z: &[f64], mu: &[f64]) -> f64 {
        match self {
            Noise::Isotropic { variance } => {
                let mut s = 0.0;
                for (a, b) in z.iter().zip(mu) {
                    let r = a - b;
                    s += r * r;
                }
                s / variance
            }
            Noise::Full { dim, precision, .. } => {
                let d = *dim;
                let mut s = 0.0;
                for i in 0..d {
                    let ri = z[i] - mu[i];
                    let row = &precision[i * d..(i + 1) * d];
                    let mut t = 0.0;
                    for j in 0..d {
                        t += row[j] * (z[j] - mu[j]);
                    }
                    s += ri * t;
                }
                s
            }
        }
    }
}

/// Lower-triangular `L` with `L L^T = A`, or `None` when `A` is not positive definite.
fn cholesky(n: usize, a: &[f64]) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(l)
}

/// `A^-1` from the Cholesky factor, column by column (two triangular solves each).
fn inverse_from_cholesky(n: usize, l: &[f64]) -> Vec<f64> {
    let mut inv = vec![0.0; n * n];
    let mut y = vec![0.0; n];
    for col in 0..n {
        for i in 0..n {
            let mut s = if i == col { 1.0 } else { 0.0 };
            for k in 0..i {
                s -= l[i * n + k] * y[k];
            }
            y[i] = s / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut s = y[i];
            for k in i + 1..n {
                s -= l[k * n + i] * inv[k * n + col];
            }
            inv[i * n + col] = s / l[i * n + i];
        }
    }
    inv
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_matrix_matches_hand_computation() {
        // R = [[2, 1], [1, 2]], R^-1 = [[2, -1], [-1, 2]] / 3; r = (1, 1): r^T R^-1 r = 2/3.
        let n = Noise::matrix("n", 2, &[2.0, 1.0, 1.0, 2.0]).unwrap();
        let d2 = n.d2(&[1.0, 1.0], &[0.0, 0.0], 1);
        assert!((d2 - (2.0 / 3.0) * 0.5).abs() < 1e-15);
    }

    #[test]
    fn isotropic_scales_by_count() {
        let n = Noise::isotropic("n", 0.25).unwrap();
        // r = 1, var 0.25 -> 4; C = (1 + 1/3) R -> 4 * 3/4 = 3.
        assert!((n.d2(&[1.0], &[0.0], 3) - 3.0).abs() < 1e-15);
    }

    #[test]
    fn rejects_bad_matrices() {
        assert!(Noise::matrix("n", 2, &[1.0, 2.0, 0.0, 1.0]).is_err());
        assert!(Noise::matrix("n", 2, &[1.0, 2.0, 2.0, 1.0]).is_err());
        assert!(Noise::matrix("n", 2, &[1.0, 0.0, 0.0]).is_err());
        assert!(Noise::diagonal("n", &[1.0, 0.0]).is_err());
        assert!(Noise::isotropic("n", f64::NAN).is_err());
        assert!(Noise::isotropic("n", -1.0).is_err());
    }
}
