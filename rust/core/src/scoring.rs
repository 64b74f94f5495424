//! Scoring (docs/model.md sections 5, 8.3 and 8.7), the one place a score is formed: the
//! likelihood's increments ([`StepModel`]), the map prior ([`MapPrior`]: BIC, none, or the
//! arrival prior's decisions), the priors of the predictive likelihood, and log-space
//! normalisation ([`Normaliser`]).

use crate::map::Extent;
use crate::noise::Noise;
use crate::options::Options;

/// `log(2 pi)`.
const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// The prior over maps (docs/model.md 5.4, 8.7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prior {
    /// The paper's BIC, `-N log k`.
    Bic,
    /// No prior: the posterior is the normalised likelihood.
    None,
    /// The arrival prior: a new place with probability `p`, else one of the compatible
    /// open slots, summed over the map's decisions.
    Arrival { new_place: NewPlace },
}

/// The arrival prior's probability of a new place.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NewPlace {
    /// Given.
    Fixed(f64),
    /// Learned: the Beta-Bernoulli predictive with pseudo-counts `a` (new) and `b` (closed).
    Learned { a: f64, b: f64 },
}

impl Default for NewPlace {
    fn default() -> Self {
        NewPlace::Learned { a: 1.0, b: 1.0 }
    }
}

/// The map prior at one step: `log p(G)` of a hypothesis from its size and the sum of its
/// arrival decisions' logs (`log_arrival`, 0 unless the prior is the arrival prior).
#[derive(Debug, Clone, Copy)]
pub(crate) struct MapPrior {
    prior: Prior,
    ln_k: f64,
}

impl MapPrior {
    pub fn new(prior: Prior, k: usize) -> Self {
        MapPrior {
            prior,
            ln_k: (k as f64).ln(),
        }
    }

    #[inline]
    pub fn log_prior(&self, vertices: u32, log_arrival: f64) -> f64 {
        match self.prior {
            // `l + -(N ln k)` is `l - N ln k` to the bit.
            Prior::Bic => -(f64::from(vertices) * self.ln_k),
            Prior::None => 0.0,
            Prior::Arrival { .. } => log_arrival,
        }
    }

    /// The score of a hypothesis: `log L + log p(G)`, normalised over the step later.
    #[inline]
    pub fn score(&self, log_lik: f64, vertices: u32, log_arrival: f64) -> f64 {
        log_lik + self.log_prior(vertices, log_arrival)
    }

    /// The arrival prior's `(log P(new vertex), log P(one closure))` for a departure by an
    /// unexplored slot from a map of `extent` with `compatible` closures the degree test
    /// keeps; `None` under the other priors. With no compatible closure the new vertex is
    /// certain.
    #[inline]
    pub fn arrival(&self, extent: Extent, compatible: u64) -> Option<(f64, f64)> {
        let Prior::Arrival { new_place } = self.prior else {
            return None;
        };
        if compatible == 0 {
            return Some((0.0, f64::NEG_INFINITY));
        }
        let p = match new_place {
            NewPlace::Fixed(p) => p,
            NewPlace::Learned { a, b } => {
                // Every edge was made by one decision: N - 1 new vertices, the rest closures.
                let new = f64::from(extent.vertices) - 1.0;
                (a + new) / (a + b + f64::from(extent.edges))
            }
        };
        Some((p.ln(), (1.0 - p).ln() - (compatible as f64).ln()))
    }
}

/// What scoring the children of one step needs beyond their own statistics.
pub(crate) struct StepModel {
    pub prior: MapPrior,
    /// The predictive likelihood's terms; `None` for the paper's.
    edge: Option<Terms>,
    vertex: Option<Terms>,
    /// The outlier mixture's terms of edges and vertices (docs/model.md 8.12); `None` when
    /// `outlier_rate` is 0.
    edge_mixture: Option<Mixture>,
    vertex_mixture: Option<Mixture>,
    /// The departures from a vertex of one, two, and three or more slots.
    departures: [Departures; 3],
}

/// Where a step may depart from a vertex, as offsets from the intended slot with their
/// log-probabilities (docs/beyond-the-paper.md); the first `.1` of the table.
type Departures = ([(i64, f64); 3], usize);

/// The departures of a step with wrong turns of probability `p`: `(0, ln(1-p))`, and when
/// `p > 0` the neighbours, `(+1, ln(p/2))` and `(-1, ln(p/2))`. With one slot there is
/// nowhere else to go; with two, both neighbours are the other slot, which takes both
/// halves.
fn departures(p: f64) -> [Departures; 3] {
    let none = (0, 0.0);
    let stay = (0, (1.0 - p).ln());
    let one = ([(0, 0.0), none, none], 1);
    if p == 0.0 {
        return [one, ([stay, none, none], 1), ([stay, none, none], 1)];
    }
    let wrong = (0.5 * p).ln();
    [
        one,
        ([stay, (1, p.ln()), none], 2),
        ([stay, (1, wrong), (-1, wrong)], 3),
    ]
}

/// A revisit's inlier-outlier mixture for one kind of element (docs/model.md 8.12): the
/// logs of the two components' weights relative to the inlier's normaliser. The odometry
/// and junction terms (8.10, 8.11) take it too, with their own dimensions.
pub(crate) struct Mixture {
    /// `log(1 - w)`.
    ln_inlier: f64,
    /// `log w - d log s`: the outlier's weight times the ratio of its normaliser.
    ln_outlier: f64,
    /// `s^2`.
    s2: f64,
}

impl Mixture {
    /// The mixture of a `d`-dimensional element; `None` when `outlier_rate` is 0.
    pub(crate) fn new(options: &Options, d: usize) -> Option<Mixture> {
        let (w, s) = (options.outlier_rate, options.outlier_scale);
        (w > 0.0).then(|| Mixture {
            ln_inlier: (-w).ln_1p(),
            ln_outlier: w.ln() - d as f64 * s.ln(),
            s2: s * s,
        })
    }

    /// `log((1 - w) e^{-d2/2} + w s^-d e^{-d2/(2 s^2)})`, by log-sum-exp.
    #[inline]
    pub(crate) fn log_ratio(&self, d2: f64) -> f64 {
        let a = self.ln_inlier - 0.5 * d2;
        let b = self.ln_outlier - 0.5 * d2 / self.s2;
        let (hi, lo) = if a >= b { (a, b) } else { (b, a) };
        if hi == f64::NEG_INFINITY {
            // An infinite d2 (an overflowed distance): impossible, not NaN.
            return hi;
        }
        hi + (lo - hi).exp().ln_1p()
    }
}

/// The predictive likelihood's terms of one kind of element (edges or vertices) at a step.
struct Terms {
    /// `log N(z; mu_0, Sigma_0)` of this step's measurement: the same for every new element.
    new: f64,
    /// `d log 2 pi + log det R`.
    norm: f64,
    d: f64,
}

impl StepModel {
    /// The model of step `k`, measured `z_e` and `z_v`; `moments` are the history's
    /// (edges, vertices), read when a prior is fitted.
    pub fn new(
        options: &Options,
        k: usize,
        z_e: &[f64],
        z_v: &[f64],
        moments: (&[Moments], &[Moments]),
    ) -> Self {
        let mut model = StepModel {
            prior: MapPrior::new(options.prior, k),
            edge: None,
            vertex: None,
            edge_mixture: Mixture::new(options, z_e.len()),
            vertex_mixture: Mixture::new(options, z_v.len()),
            departures: departures(options.p_slip),
        };
        if let Likelihood::Predictive {
            edge_prior,
            vertex_prior,
        } = &options.likelihood
        {
            let terms = |given: &Option<Gaussian>, moments: &[Moments], r: &Noise, z: &[f64]| {
                let prior = given
                    .clone()
                    .unwrap_or_else(|| Gaussian::fitted(&moments[k], r));
                Terms {
                    new: prior.log_pdf(z),
                    norm: log_norm(r, z.len()),
                    d: z.len() as f64,
                }
            };
            model.edge = Some(terms(edge_prior, moments.0, &options.edge_noise, z_e));
            model.vertex = Some(terms(vertex_prior, moments.1, &options.vertex_noise, z_v));
        }
        model
    }

    /// The departures from a vertex of `degree` slots: offsets from the intended slot and
    /// their log-probabilities.
    #[inline]
    pub fn departures(&self, degree: u32) -> &[(i64, f64)] {
        let (table, n) = &self.departures[degree.clamp(1, 3) as usize - 1];
        &table[..*n]
    }

    /// A child's score at this step ([`MapPrior::score`]).
    #[inline]
    pub fn score(&self, log_lik: f64, log_arrival: f64, extent: Extent) -> f64 {
        self.prior.score(log_lik, extent.vertices, log_arrival)
    }

    /// The increment of a revisited edge with `count` earlier measurements at `d2`.
    #[inline]
    pub fn revisit_edge(&self, d2: f64, count: u32) -> f64 {
        revisit(self.edge.as_ref(), self.edge_mixture.as_ref(), d2, count)
    }

    /// The increment of a revisited vertex with `count` earlier measurements at `d2`.
    #[inline]
    pub fn revisit_vertex(&self, d2: f64, count: u32) -> f64 {
        revisit(
            self.vertex.as_ref(),
            self.vertex_mixture.as_ref(),
            d2,
            count,
        )
    }

    /// The increment of a new edge.
    pub fn new_edge(&self) -> f64 {
        self.edge.as_ref().map_or(0.0, |t| t.new)
    }

    /// The increment of a new vertex.
    pub fn new_vertex(&self) -> f64 {
        self.vertex.as_ref().map_or(0.0, |t| t.new)
    }
}

/// A revisit's increment: `-1/2 d^2` (or with outliers the mixture's log-ratio), and with
/// the predictive likelihood the density's normalisation with the covariance `(1 + 1/M) R`
/// of `M` earlier measurements.
#[inline]
fn revisit(terms: Option<&Terms>, mixture: Option<&Mixture>, d2: f64, count: u32) -> f64 {
    let fit = mixture.map_or(-0.5 * d2, |m| m.log_ratio(d2));
    match terms {
        None => fit,
        Some(t) => fit - 0.5 * (t.norm + t.d * (1.0 / f64::from(count)).ln_1p()),
    }
}

/// `d log 2 pi + log det R`: the log-normalisation of a `d`-dimensional Gaussian density.
fn log_norm(covariance: &Noise, d: usize) -> f64 {
    d as f64 * LN_2PI + covariance.log_det(d)
}

/// The rank of a dormant branch's score (docs/model.md 8.4): the score rounded down to a
/// multiple of 2^-30. Branches whose scores are equal in exact arithmetic (the same terms
/// added in another order, a slip now and a straight move later or the other way round)
/// differ in their last bits; their tie must go to the order of dropping, not to rounding.
#[inline]
pub(crate) fn dormant_rank(score: f64) -> f64 {
    // Scaling by a power of two is exact, so the rank is a function of the score alone.
    (score * (1u64 << 30) as f64).floor()
}

/// `log(x_i / sum_j x_j)` for each `x_i` given as logs, or `None` when every term is
/// `-inf` (or there is none). Computed as `(x_i - max) - log sum exp(x_j - max)`, so that
/// the result stays exact however large the logs are (with `x_i - (max + log sum)`, the
/// log sum vanishes next to a max of 1e300).
pub fn log_normalise(xs: &[f64]) -> Option<Vec<f64>> {
    let n = Normaliser::of(|| xs.iter().copied())?;
    Some(xs.iter().map(|&x| n.log_posterior(x)).collect())
}

/// The normaliser of logs that may be spread over several buffers: `of` visits them
/// (twice, in the same order, so that the sum is the same whatever holds them).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Normaliser {
    max: f64,
    ln_sum: f64,
}

impl Normaliser {
    /// `None` when every term is `-inf` (or there is none).
    pub fn of<I: Iterator<Item = f64>>(xs: impl Fn() -> I) -> Option<Normaliser> {
        let max = xs().fold(f64::NEG_INFINITY, f64::max);
        if max == f64::NEG_INFINITY {
            return None;
        }
        Some(Normaliser::with_terms(max, xs().map(|x| (x - max).exp())))
    }

    /// The normaliser of logs whose largest is `max` (finite), from their terms
    /// `exp(x - max)` in order: the exponentials may be taken elsewhere (on several threads)
    /// and the sum, added in the same order, stays the same.
    pub fn with_terms(max: f64, terms: impl Iterator<Item = f64>) -> Normaliser {
        Normaliser {
            max,
            ln_sum: terms.sum::<f64>().ln(),
        }
    }

    /// `log(x_i / sum_j x_j)` of one term given as its log.
    #[inline]
    pub fn log_posterior(&self, x: f64) -> f64 {
        (x - self.max) - self.ln_sum
    }
}

/// How a child's log-likelihood grows (MODEL.md section 5, docs/beyond-the-paper.md).
#[derive(Debug, Clone, PartialEq)]
pub enum Likelihood {
    /// Eq. 4-5 read literally: a revisited element adds `-1/2 d^2`, a new one 0.
    Paper,
    /// Full Gaussian densities; a new element's first measurement has the density of its
    /// kind's prior, fitted to the measurements so far when `None`.
    Predictive {
        edge_prior: Option<Gaussian>,
        vertex_prior: Option<Gaussian>,
    },
}

/// A Gaussian density `N(mean, covariance)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    pub mean: Vec<f64>,
    pub covariance: Noise,
}

impl Gaussian {
    /// `log N(z; mean, covariance)`.
    pub fn log_pdf(&self, z: &[f64]) -> f64 {
        let d = self.mean.len();
        let q = self.covariance.quadratic(z, &self.mean);
        let ln = -0.5 * q - 0.5 * log_norm(&self.covariance, d);
        if ln.is_nan() {
            f64::NEG_INFINITY
        } else {
            ln
        }
    }

    /// The prior fitted to measurements with these running moments: their mean, and their
    /// covariance (divided by the count) plus the noise `r`.
    pub(crate) fn fitted(m: &Moments, r: &Noise) -> Gaussian {
        let d = m.mean.len();
        let n = m.count as f64;
        let mut cov = r.covariance(d);
        for (c, s) in cov.iter_mut().zip(&m.m2) {
            *c += s / n;
        }
        // Symmetric by construction; S + R is positive definite whenever R is, up to
        // rounding, which the noise's own check then reports.
        let covariance = Noise::matrix("fitted prior", d, &cov).unwrap_or_else(|_| r.clone());
        Gaussian {
            mean: m.mean.clone(),
            covariance,
        }
    }
}

/// Running mean and sum of outer products of deviations (Welford) of a kind of
/// measurement: what a fitted prior needs.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Moments {
    pub count: u64,
    pub mean: Vec<f64>,
    /// Row-major `d x d`.
    pub m2: Vec<f64>,
}

impl Moments {
    pub fn new(d: usize) -> Self {
        Moments {
            count: 0,
            mean: vec![0.0; d],
            m2: vec![0.0; d * d],
        }
    }

    /// These moments with `z` added.
    pub fn with(&self, z: &[f64]) -> Moments {
        let d = z.len();
        let mut next = self.clone();
        next.count += 1;
        let n = next.count as f64;
        let before: Vec<f64> = z.iter().zip(&self.mean).map(|(x, m)| x - m).collect();
        for (m, b) in next.mean.iter_mut().zip(&before) {
            *m += b / n;
        }
        // (z - mean_before)(z - mean_after)^T, written symmetrically.
        let shrink = (n - 1.0) / n;
        for i in 0..d {
            for j in 0..d {
                next.m2[i * d + j] += before[i] * before[j] * shrink;
            }
        }
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/beyond-the-paper.md: the intended slot with `1 - p`, each neighbour with `p/2`;
    /// with two slots the other takes both halves, with one the only slot takes all.
    #[test]
    fn departures_share_a_step_by_the_slip_rule() {
        for p in [0.0, 0.05, 0.3] {
            let noise = || Noise::isotropic("n", 1.0).unwrap();
            let options = Options {
                p_slip: p,
                ..Options::new(noise(), noise())
            };
            let model = StepModel::new(&options, 2, &[1.0], &[1.0], (&[], &[]));
            for degree in 1..=5 {
                let departures = model.departures(degree);
                let offsets: Vec<i64> = departures.iter().map(|d| d.0).collect();
                let expected: &[i64] = match (p == 0.0, degree) {
                    (true, _) | (_, 1) => &[0],
                    (false, 2) => &[0, 1],
                    _ => &[0, 1, -1],
                };
                assert_eq!(offsets, expected, "p {p}, degree {degree}");
                let total: f64 = departures.iter().map(|d| d.1.exp()).sum();
                assert!(
                    (total - 1.0).abs() < 1e-15,
                    "p {p}, degree {degree}: {total}"
                );
            }
            if p > 0.0 {
                assert_eq!(model.departures(2)[1].1, p.ln());
                assert_eq!(model.departures(4)[2].1, (p / 2.0).ln());
            }
        }
    }

    /// docs/model.md 8.12: the mixture's increment is the paper's when `w` is 0, tends to
    /// `log(1 - w) - d2/2` near the mean and to the outliers' `log(w s^-d) - d2/(2 s^2)`
    /// far out, finite however far.
    #[test]
    fn outlier_increments_follow_the_mixture() {
        let noise = || Noise::isotropic("n", 1.0).unwrap();
        let with = |w: f64| Options {
            outlier_rate: w,
            outlier_scale: 10.0,
            ..Options::new(noise(), noise())
        };
        let paper = StepModel::new(&with(0.0), 2, &[1.0, 2.0], &[1.0], (&[], &[]));
        assert_eq!(paper.revisit_edge(7.5, 1), -3.75);
        let (w, s): (f64, f64) = (0.05, 10.0);
        let model = StepModel::new(&with(w), 2, &[1.0, 2.0], &[1.0], (&[], &[]));
        for d2 in [0.0f64, 1.0, 16.0, 50.0, 400.0] {
            let mixture = (1.0 - w) * (-0.5 * d2).exp() + w / (s * s) * (-0.5 * d2 / (s * s)).exp();
            let got = model.revisit_edge(d2, 3);
            assert!((got - mixture.ln()).abs() < 1e-12, "d2 {d2}: {got}");
            let one = (1.0 - w) * (-0.5 * d2).exp() + w / s * (-0.5 * d2 / (s * s)).exp();
            assert!((model.revisit_vertex(d2, 3) - one.ln()).abs() < 1e-12);
        }
        assert_eq!(model.revisit_edge(f64::INFINITY, 1), f64::NEG_INFINITY);
        let far = model.revisit_edge(1e6, 1);
        let outlier = w.ln() - 2.0 * s.ln() - 0.5e6 / (s * s);
        assert!((far - outlier).abs() < 1e-9, "{far} vs {outlier}");
    }

    #[test]
    fn normalising_is_stable_at_any_scale() {
        for scale in [0.0, 1000.0, -1e300, 1e300] {
            let p = log_normalise(&[scale, scale, scale, scale]).unwrap();
            assert!(
                p.iter().all(|&x| (x + 4f64.ln()).abs() < 1e-12),
                "{scale}: {p:?}"
            );
        }
        let p = log_normalise(&[0.0, f64::NEG_INFINITY]).unwrap();
        assert_eq!(p, vec![0.0, f64::NEG_INFINITY]);
        assert_eq!(log_normalise(&[]), None);
        assert_eq!(log_normalise(&[f64::NEG_INFINITY]), None);
    }
}
