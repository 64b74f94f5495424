//! Odometry, junction shape and heading (docs/model.md 8.10, 8.11, 8.13): what the robot
//! sensed at every time beyond the paper's measurements ([`Track`], shared by every
//! hypothesis), the per-vertex state a hypothesis keeps for them, and one step's increments
//! ([`StepGeometry`]).
//!
//! The per-vertex state lives in the vertex's statistics vector, after the `d_v` means of
//! its measurement: the time of its last visit (with `odometry_drift`), then its mean
//! junction angles in the frame of its slot 0, padded with zeros to
//! [`JUNCTION_DEGREE_LIMIT`] (with `junction_sd`), then the filtered direction of its slot 0
//! in the odometry frame and that direction's variance (with `heading`). So a child shares
//! it with its parent like every other statistic, and the tree stores it without knowing
//! what it is.

use crate::error::{Error, Result};
use crate::options::Options;
use crate::scoring::{Likelihood, Mixture};

/// The most corridors a place may have while `junction_sd` is on: the width of the junction
/// means every vertex's statistics reserve.
pub const JUNCTION_DEGREE_LIMIT: u32 = 8;

const TWO_PI: f64 = std::f64::consts::TAU;
const PI: f64 = std::f64::consts::PI;
/// `log(2 pi)`.
const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// What the robot sensed at one time beyond the paper's measurements; each part is read
/// only when the option that scores it is on.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Sensed<'a> {
    /// The odometry pose `(x, y, theta)` on arrival, in the robot's own odometry frame.
    pub odometry: Option<[f64; 3]>,
    /// The odometry's distance counter on arrival.
    pub distance: Option<f64>,
    /// The junction angles from the corridor arrived by, counter-clockwise.
    pub junction_angles: Option<&'a [f64]>,
}

/// The argument names of one time's inputs: the start's or a step's.
#[derive(Clone, Copy)]
pub(crate) struct Names {
    pub odometry: &'static str,
    pub distance: &'static str,
    pub junction_angles: &'static str,
    pub degree: &'static str,
}

pub(crate) const START: Names = Names {
    odometry: "initial_odometry",
    distance: "initial_distance",
    junction_angles: "initial_junction_angles",
    degree: "initial_degree",
};

pub(crate) const STEP: Names = Names {
    odometry: "odometry",
    distance: "distance",
    junction_angles: "junction_angles",
    degree: "degree",
};

/// Where a vertex's statistics hold what:
/// `[means (d_v) | last visit | junction means | heading, its variance]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Layout {
    pub d_v: usize,
    pub visit: bool,
    pub junction: bool,
    pub heading: bool,
}

impl Layout {
    pub fn of(options: &Options, d_v: usize) -> Self {
        Layout {
            d_v,
            visit: options.odometry_drift.is_some(),
            junction: options.junction_sd.is_some(),
            heading: options.heading,
        }
    }

    /// Values per vertex.
    pub fn width(&self) -> usize {
        self.heading_start() + 2 * usize::from(self.heading)
    }

    /// Where the junction means start in a vertex's statistics.
    fn junction_start(&self) -> usize {
        self.d_v + usize::from(self.visit)
    }

    /// Where the heading state starts in a vertex's statistics.
    fn heading_start(&self) -> usize {
        self.junction_start() + self.junction_width()
    }

    fn junction_width(&self) -> usize {
        if self.junction {
            JUNCTION_DEGREE_LIMIT as usize
        } else {
            0
        }
    }

    /// The last visit of a vertex with these statistics.
    pub fn last_visit(&self, stats: &[f64]) -> Option<usize> {
        self.visit.then(|| stats[self.d_v] as usize)
    }

    /// The last visit as stored, checked: `usize::MAX` (later than any step) for a value no
    /// step writes (negative, fractional, not finite), which the plain cast of
    /// [`Layout::last_visit`] would saturate into a valid-looking time. For what leaves the
    /// engine (hypotheses, a checkpoint's checks), not the scoring's hot path.
    pub fn recorded_visit(&self, stats: &[f64]) -> Option<usize> {
        self.visit.then(|| {
            let j = stats[self.d_v];
            if j >= 0.0 && j.fract() == 0.0 && j < usize::MAX as f64 {
                j as usize
            } else {
                usize::MAX
            }
        })
    }

    /// The junction means (all `JUNCTION_DEGREE_LIMIT` of them, padding included).
    pub fn junction_means<'s>(&self, stats: &'s [f64]) -> Option<&'s [f64]> {
        let start = self.junction_start();
        self.junction
            .then(|| &stats[start..start + self.junction_width()])
    }

    /// The heading state `(direction of slot 0, its variance)` (docs/model.md 8.13).
    pub fn heading_state<'s>(&self, stats: &'s [f64]) -> Option<&'s [f64]> {
        let start = self.heading_start();
        self.heading.then(|| &stats[start..start + 2])
    }

    /// The statistics of a vertex first seen at time `k`: measured `z_v`, angles `angles`,
    /// odometry heading `theta` (read with `heading`).
    pub fn fresh(
        &self,
        z_v: &[f64],
        k: usize,
        angles: Option<&[f64]>,
        theta: Option<f64>,
    ) -> Vec<f64> {
        let mut stats = z_v.to_vec();
        if self.visit {
            stats.push(k as f64);
        }
        if self.junction {
            let end = stats.len() + self.junction_width();
            stats.extend_from_slice(angles.unwrap_or(&[]));
            stats.resize(end, 0.0);
        }
        if self.heading {
            // A place is discovered by its slot 0, straight behind the robot; the start
            // need not face away from a corridor, so its direction waits for a revisit.
            let theta = theta.expect("heading needs the odometry");
            stats.push(wrap(theta + PI));
            stats.push(if k == 0 { f64::INFINITY } else { 0.0 });
        }
        stats
    }
}

/// What every time sensed, for the options that are on: shared by every hypothesis.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Track {
    /// Per time `0..=k` (empty unless `odometry_drift`): pose, distance counter, and the
    /// moments `S1`, `S2 = (xx, xy, yy)` of the odometry path up to it.
    pub poses: Vec<[f64; 3]>,
    pub distances: Vec<f64>,
    s1: Vec<[f64; 2]>,
    s2: Vec<[f64; 3]>,
    /// The junction angles of every time, one after another (empty unless `junction_sd`).
    pub angles: Vec<f64>,
    /// Where each time's angles start in `angles`.
    starts: Vec<usize>,
}

impl Track {
    /// Bytes the track holds on the heap.
    pub(crate) fn heap_bytes(&self) -> usize {
        use crate::arena::heap_bytes;
        heap_bytes(&self.poses)
            + heap_bytes(&self.distances)
            + heap_bytes(&self.s1)
            + heap_bytes(&self.s2)
            + heap_bytes(&self.angles)
            + heap_bytes(&self.starts)
    }

    /// Append the inputs of the next time (the start first), checked; on error nothing
    /// changes.
    pub fn push(
        &mut self,
        options: &Options,
        degree: u32,
        sensed: &Sensed<'_>,
        names: Names,
    ) -> Result<()> {
        let pose = match options.odometry_drift {
            Some(_) => Some(self.checked_pose(sensed, names)?),
            None => None,
        };
        let angles = match options.junction_sd {
            Some(_) => Some(checked_angles(sensed.junction_angles, degree, names)?),
            None => None,
        };
        if let Some((pose, s)) = pose {
            self.push_pose(pose, s);
        }
        if let Some(angles) = angles {
            self.starts.push(self.angles.len());
            self.angles.extend_from_slice(angles);
        }
        Ok(())
    }

    /// Take the last time back.
    pub fn pop(&mut self) {
        if self.poses.pop().is_some() {
            self.distances.pop();
            self.s1.pop();
            self.s2.pop();
        }
        if let Some(start) = self.starts.pop() {
            self.angles.truncate(start);
        }
    }

    /// The pose and distance of the next time, checked against the last one.
    fn checked_pose(&self, sensed: &Sensed<'_>, names: Names) -> Result<([f64; 3], f64)> {
        let Some(pose) = sensed.odometry else {
            return Err(Error::invalid(
                names.odometry,
                format!("is needed with odometry_drift: pass the odometry pose (x, y, theta) on arrival, with {}", names.distance),
            ));
        };
        if let Some(bad) = pose.iter().find(|v| !v.is_finite()) {
            return Err(Error::invalid(
                names.odometry,
                format!("must be a finite pose (x, y, theta); got {bad}"),
            ));
        }
        // The distance counter starts at 0 unless the start gives it.
        let s = match (sensed.distance, self.distances.last()) {
            (Some(s), _) => s,
            (None, None) => 0.0,
            (None, Some(_)) => {
                return Err(Error::invalid(
                    names.distance,
                    "must be given with odometry: the odometry's distance counter on arrival",
                ))
            }
        };
        if !s.is_finite() {
            return Err(Error::invalid(
                names.distance,
                format!("must be finite; got {s}"),
            ));
        }
        if let Some(&last) = self.distances.last() {
            if s <= last {
                return Err(Error::invalid(
                    names.distance,
                    format!("must increase strictly (every step drives a corridor); got {s} after {last}"),
                ));
            }
        }
        Ok((pose, s))
    }

    /// docs/model.md 8.10: the step's chord from `a` (the last position) to `b`, driven
    /// for `l`, adds `l (a + b) / 2` to `S1` and `l ((a a^T + b b^T) / 3 + (a b^T + b a^T) / 6)`
    /// to `S2`.
    fn push_pose(&mut self, pose: [f64; 3], s: f64) {
        let (s1, s2) = match (self.poses.last(), self.s1.last(), self.s2.last()) {
            (Some(p), Some(m1), Some(m2)) => {
                let l = s - self.distances.last().expect("one per pose");
                let (a, b) = ([p[0], p[1]], [pose[0], pose[1]]);
                let chord = |i: usize, j: usize| {
                    (a[i] * a[j] + b[i] * b[j]) / 3.0 + (a[i] * b[j] + b[i] * a[j]) / 6.0
                };
                (
                    [
                        m1[0] + l * (a[0] + b[0]) / 2.0,
                        m1[1] + l * (a[1] + b[1]) / 2.0,
                    ],
                    [
                        m2[0] + l * chord(0, 0),
                        m2[1] + l * chord(0, 1),
                        m2[2] + l * chord(1, 1),
                    ],
                )
            }
            _ => ([0.0; 2], [0.0; 3]),
        };
        self.poses.push(pose);
        self.distances.push(s);
        self.s1.push(s1);
        self.s2.push(s2);
    }

    /// The junction angles of time `k`.
    pub fn angles_at(&self, k: usize) -> &[f64] {
        let end = self.starts.get(k + 1).copied().unwrap_or(self.angles.len());
        &self.angles[self.starts[k]..end]
    }

    /// Rebuild a track from its poses, distances and angles (a checkpoint's), checking them
    /// as a step would.
    pub fn rebuild(
        options: &Options,
        degrees: &[u32],
        poses: &[[f64; 3]],
        distances: &[f64],
        angles: &[f64],
    ) -> Result<Track> {
        let mut track = Track::default();
        let mut at = 0;
        for (i, &degree) in degrees.iter().enumerate() {
            let n = if options.junction_sd.is_some() {
                degree as usize
            } else {
                0
            };
            let sensed = Sensed {
                odometry: poses.get(i).copied(),
                distance: distances.get(i).copied(),
                junction_angles: angles.get(at..at + n),
            };
            at += n;
            track.push(options, degree, &sensed, if i == 0 { START } else { STEP })?;
        }
        Ok(track)
    }
}

/// The angles of a place of `degree` corridors, checked (docs/model.md 8.11).
fn checked_angles(angles: Option<&[f64]>, degree: u32, names: Names) -> Result<&[f64]> {
    let name = names.junction_angles;
    let Some(angles) = angles else {
        return Err(Error::invalid(
            name,
            format!("is needed with junction_sd: pass the {degree} angles between the place's corridors, counter-clockwise from the one arrived by"),
        ));
    };
    if degree > JUNCTION_DEGREE_LIMIT {
        return Err(Error::invalid(
            names.degree,
            format!("with junction_sd a place has at most {JUNCTION_DEGREE_LIMIT} corridors (JUNCTION_DEGREE_LIMIT); got {degree}"),
        ));
    }
    if angles.len() != degree as usize {
        return Err(Error::invalid(
            name,
            format!(
                "has {} angles but the place has degree {degree}; pass one per corridor",
                angles.len()
            ),
        ));
    }
    if let Some(bad) = angles.iter().find(|v| !v.is_finite()) {
        return Err(Error::invalid(name, format!("must be finite; got {bad}")));
    }
    let sum: f64 = angles.iter().sum();
    if (sum - TWO_PI).abs() > 1e-6 {
        return Err(Error::invalid(
            name,
            format!("must sum to 2 pi (within 1e-6); got {sum}"),
        ));
    }
    Ok(angles)
}

/// The geometry of one step `k`: what scoring a child needs beyond its statistics.
pub(crate) struct StepGeometry<'a> {
    track: &'a Track,
    layout: Layout,
    k: usize,
    predictive: bool,
    /// `(sigma_t^2, sigma_theta^2)`.
    drift: Option<(f64, f64)>,
    /// `rho^2`.
    radius2: Option<f64>,
    /// `sigma_J^2`.
    junction_var: Option<f64>,
    /// The outlier mixture (docs/model.md 8.12) of the odometry residual (dimension 2), of
    /// this step's junction shape (dimension `deg - 1`) and of the heading (dimension 1);
    /// `None` when `outlier_rate` is 0.
    odometry_mixture: Option<Mixture>,
    junction_mixture: Option<Mixture>,
    heading_mixture: Option<Mixture>,
    /// `(w, s^2)` for the layout term's outlier hole, when `outlier_rate` > 0.
    outliers: Option<(f64, f64)>,
    /// The statistics of a new vertex at this step, without its measurement means.
    fresh_tail: Vec<f64>,
}

impl<'a> StepGeometry<'a> {
    /// The geometry of step `k` (`None` when neither option is on).
    pub fn new(options: &Options, track: &'a Track, d_v: usize, k: usize) -> Option<Self> {
        let layout = Layout::of(options, d_v);
        if !layout.visit && !layout.junction {
            return None;
        }
        let angles = layout.junction.then(|| track.angles_at(k));
        let theta = track.poses.get(k).map(|p| p[2]);
        let fresh_tail = layout.fresh(&[], k, angles, theta);
        let outliers = (options.outlier_rate > 0.0).then_some((
            options.outlier_rate,
            options.outlier_scale * options.outlier_scale,
        ));
        Some(StepGeometry {
            track,
            layout,
            k,
            predictive: matches!(options.likelihood, Likelihood::Predictive { .. }),
            drift: options.odometry_drift.map(|(t, h)| (t * t, h * h)),
            radius2: options.layout_radius.map(|r| r * r),
            junction_var: options.junction_sd.map(|s| s * s),
            odometry_mixture: layout.visit.then(|| Mixture::new(options, 2)).flatten(),
            junction_mixture: angles.and_then(|a| Mixture::new(options, a.len() - 1)),
            heading_mixture: layout.heading.then(|| Mixture::new(options, 1)).flatten(),
            outliers,
            fresh_tail,
        })
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The residual `r = p_k - p_j` of a revisit at this step of a place last visited at
    /// time `j`, and its covariance `Sigma` as `(xx, xy, yy)` (docs/model.md 8.10).
    fn residual(&self, j: usize) -> ([f64; 2], [f64; 3]) {
        let (st2, sh2) = self.drift.expect("odometry_drift is on");
        let t = self.track;
        let (k, d) = (self.k, t.distances[self.k] - t.distances[j]);
        let c = [t.poses[j][0], t.poses[j][1]];
        let ds1 = [t.s1[k][0] - t.s1[j][0], t.s1[k][1] - t.s1[j][1]];
        let ds2 = [
            t.s2[k][0] - t.s2[j][0],
            t.s2[k][1] - t.s2[j][1],
            t.s2[k][2] - t.s2[j][2],
        ];
        let m = |i: usize, jj: usize, s2: f64| {
            s2 - ds1[i] * c[jj] - c[i] * ds1[jj] + d * (c[i] * c[jj])
        };
        let (mxx, mxy, myy) = (m(0, 0, ds2[0]), m(0, 1, ds2[1]), m(1, 1, ds2[2]));
        let tr = mxx + myy;
        let cov = [
            st2 * d + sh2 * (tr - mxx),
            sh2 * -mxy,
            st2 * d + sh2 * (tr - myy),
        ];
        let r = [t.poses[k][0] - c[0], t.poses[k][1] - c[1]];
        (r, cov)
    }

    /// `d^2_o` and `Delta_o` of a revisit of a place last visited at time `j`: with
    /// outliers the mixture's log-ratio instead of `-d^2/2` (docs/model.md 8.12).
    pub fn revisit(&self, j: usize) -> (f64, f64) {
        let (r, cov) = self.residual(j);
        let (q, det) = quadratic(r, cov);
        let d2 = if q.is_nan() { f64::INFINITY } else { q };
        let mut inc = fit(self.odometry_mixture.as_ref(), d2);
        if self.predictive {
            inc -= 0.5 * (2.0 * LN_2PI + det.ln());
        }
        (d2, inc)
    }

    /// `log L` of a new vertex after its measurement increments: the predictive constant
    /// of its position, the layout term over the parent's vertices (their statistics in
    /// vertex order), then the junction's constant (docs/model.md 8.10, 8.11).
    pub fn new_vertex<'s>(&self, ll: f64, vertices: impl Iterator<Item = &'s [f64]>) -> f64 {
        let mut ll = ll;
        if self.drift.is_some() {
            let t = self.track;
            if self.predictive {
                let l = t.distances[self.k] - t.distances[self.k - 1];
                ll += -(std::f64::consts::PI * (l * l)).ln();
            }
            if let Some(rho2) = self.radius2 {
                let mut total = 0.0;
                for stats in vertices {
                    let j = self.layout.last_visit(stats).expect("odometry_drift is on");
                    let (r, cov) = self.residual(j);
                    let hole = |scale: f64| {
                        let s = [scale * cov[0] + rho2, scale * cov[1], scale * cov[2] + rho2];
                        let (q, det) = quadratic(r, s);
                        (rho2 / det.sqrt()) * (-0.5 * q).exp()
                    };
                    total += match self.outliers {
                        None => (-hole(1.0)).ln_1p(),
                        // The drift's outlier component widens a second, shallower hole.
                        Some((w, s2)) => (-((1.0 - w) * hole(1.0) + w * hole(s2))).ln_1p(),
                    };
                }
                ll += total;
            }
        }
        if self.junction_var.is_some() && self.predictive {
            let deg = self.track.angles_at(self.k).len();
            let ln_factorial: f64 = (2..deg).map(|i| (i as f64).ln()).sum();
            ll += ln_factorial - (deg - 1) as f64 * LN_2PI;
        }
        if self.layout.heading && self.predictive {
            // A new place's slot 0 points anywhere: uniform on the circle.
            ll -= LN_2PI;
        }
        ll
    }

    /// `d^2_J` and `Delta_J` of arriving by local slot `arrival` at a vertex of `degree`
    /// slots whose statistics are `stats` (`count` measurements), and its new junction
    /// means into `out` (the whole padded width). A vertex of another degree than sensed
    /// cannot be this place: `+inf`, `-inf`, means unchanged.
    pub fn junction(
        &self,
        stats: &[f64],
        count: u32,
        arrival: u32,
        degree: u32,
        out: &mut [f64],
    ) -> (f64, f64) {
        let var = self.junction_var.expect("junction_sd is on");
        let mu = self
            .layout
            .junction_means(stats)
            .expect("junction_sd is on");
        let gaps = self.track.angles_at(self.k);
        let deg = gaps.len();
        out.copy_from_slice(mu);
        if degree as usize != deg {
            return (f64::INFINITY, f64::NEG_INFINITY);
        }
        let (a, m) = (arrival as usize, f64::from(count));
        // e_0 = 0, e_i = r_0 + ... + r_{i-1}, r = rotated - mu; `out` holds the rotated.
        let mut e = [0.0; JUNCTION_DEGREE_LIMIT as usize];
        let mut run = 0.0;
        for i in 0..deg {
            let rotated = gaps[(i + deg - a % deg) % deg];
            e[i] = run;
            run += rotated - mu[i];
            out[i] = rotated;
        }
        let mean = e[..deg].iter().sum::<f64>() / deg as f64;
        let ss: f64 = e[..deg].iter().map(|x| (x - mean) * (x - mean)).sum();
        let spread = (1.0 + 1.0 / m) * var;
        let d2 = ss / spread;
        let mut inc = fit(self.junction_mixture.as_ref(), d2);
        if self.predictive {
            inc -= 0.5 * ((deg - 1) as f64 * (TWO_PI * spread).ln() + (deg as f64).ln());
        }
        for i in 0..deg {
            out[i] = mu[i] + (out[i] - mu[i]) / (m + 1.0);
        }
        (d2, inc)
    }

    /// `d^2_h` and `Delta_h` of arriving by local slot `arrival` at a vertex of `degree`
    /// slots whose statistics are `stats`, and its new heading state into `out`
    /// (docs/model.md 8.13): a Kalman filter on the direction of the place's slot 0, whose
    /// drift since the last visit is the heading drift's.
    pub fn heading(
        &self,
        stats: &[f64],
        arrival: u32,
        degree: u32,
        out: &mut [f64; 2],
    ) -> (f64, f64) {
        let layout = &self.layout;
        let state = layout.heading_state(stats).expect("heading is on");
        out.copy_from_slice(state);
        let gaps = self.track.angles_at(self.k);
        let deg = gaps.len();
        if degree as usize != deg {
            return (f64::INFINITY, f64::NEG_INFINITY);
        }
        let (_, sh2) = self.drift.expect("heading needs odometry_drift");
        let var_j = self.junction_var.expect("heading needs junction_sd");
        let a = arrival as usize % deg;
        let mut phi = self.track.poses[self.k][2] + PI;
        for g in &gaps[..(deg - a) % deg] {
            phi += g;
        }
        let v = if a == 0 { 0.0 } else { 2.0 * var_j };
        let (mean, p) = (state[0], state[1]);
        if p == f64::INFINITY {
            // The start's direction, seen for the first time: nothing to compare.
            *out = [wrap(phi), v];
            let inc = if self.predictive { -LN_2PI } else { 0.0 };
            return (0.0, inc);
        }
        let j = layout
            .last_visit(stats)
            .expect("heading needs odometry_drift");
        let t = self.track;
        let q = p + sh2 * (t.distances[self.k] - t.distances[j]);
        let s = q + v;
        let h = wrap(phi - mean);
        // Not a number only from a damaged state; such a vertex cannot be this place.
        let d2 = match h * h / s {
            q if q.is_nan() => f64::INFINITY,
            q => q,
        };
        let mut inc = fit(self.heading_mixture.as_ref(), d2);
        if self.predictive {
            inc -= 0.5 * (TWO_PI * s).ln();
        }
        *out = [wrap(mean + q / s * h), q * v / s];
        (d2, inc)
    }

    /// The heading part of a vertex's statistics, for [`StepGeometry::heading`] to fill.
    pub fn heading_part<'s>(&self, stats: &'s mut [f64]) -> &'s mut [f64] {
        let start = self.layout.heading_start();
        &mut stats[start..start + 2]
    }

    /// The statistics tail of a vertex visited now: last visit `k`, the junction means
    /// (already in `out`'s junction part when junction_sd is on).
    pub fn stamp(&self, stats: &mut [f64]) {
        if self.layout.visit {
            stats[self.layout.d_v] = self.k as f64;
        }
    }

    /// The junction part of a vertex's statistics, for [`StepGeometry::junction`] to fill.
    pub fn junction_part<'s>(&self, stats: &'s mut [f64]) -> &'s mut [f64] {
        let start = self.layout.junction_start();
        &mut stats[start..start + self.layout.junction_width()]
    }

    /// A new vertex's statistics after its measurement means.
    pub fn fresh_tail(&self) -> &[f64] {
        &self.fresh_tail
    }
}

/// An angle in `[-pi, pi)`.
#[inline]
fn wrap(x: f64) -> f64 {
    (x + PI).rem_euclid(TWO_PI) - PI
}

/// A revisit's fit at `d2`: `-d^2/2`, or with outliers the mixture's log-ratio.
#[inline]
fn fit(mixture: Option<&Mixture>, d2: f64) -> f64 {
    mixture.map_or(-0.5 * d2, |m| m.log_ratio(d2))
}

/// `r^T S^-1 r` and `det S` of a symmetric 2x2 `S = (xx, xy, yy)`.
#[inline]
fn quadratic(r: [f64; 2], s: [f64; 3]) -> (f64, f64) {
    let det = s[0] * s[2] - s[1] * s[1];
    let q = (r[0] * r[0] * s[2] - 2.0 * r[0] * r[1] * s[1] + r[1] * r[1] * s[0]) / det;
    (q, det)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Noise;

    fn options(drift: Option<(f64, f64)>, junction: Option<f64>, predictive: bool) -> Options {
        let noise = || Noise::isotropic("n", 1.0).unwrap();
        Options {
            odometry_drift: drift,
            junction_sd: junction,
            likelihood: if predictive {
                Likelihood::Predictive {
                    edge_prior: None,
                    vertex_prior: None,
                }
            } else {
                Likelihood::Paper
            },
            ..Options::new(noise(), noise())
        }
    }

    /// docs/model.md 8.10, `tests/test_drift.py`: an out-and-back drive of length `L` along
    /// `u` has `M = 2/3 L^3 u u^T`, so `Sigma = sigma_t^2 2L I + sigma_theta^2 2/3 L^3 (I - u u^T)`.
    #[test]
    fn an_out_and_back_drive_has_the_hand_derived_covariance() {
        let o = options(Some((0.1, 0.05)), None, true);
        let mut track = Track::default();
        let l = 4.0;
        for (i, x) in [0.0, l, 0.0].into_iter().enumerate() {
            let sensed = Sensed {
                odometry: Some([x, 0.0, 0.0]),
                distance: Some(l * i as f64),
                junction_angles: None,
            };
            track.push(&o, 1, &sensed, STEP).unwrap();
        }
        let g = StepGeometry::new(&o, &track, 1, 2).unwrap();
        let (r, cov) = g.residual(0);
        assert_eq!(r, [0.0, 0.0]);
        let along = 0.01 * 2.0 * l;
        let across = along + 0.0025 * 2.0 / 3.0 * l * l * l;
        assert!((cov[0] - along).abs() < 1e-12, "{cov:?}");
        assert!(
            cov[1].abs() < 1e-12 && (cov[2] - across).abs() < 1e-12,
            "{cov:?}"
        );
        let (d2, inc) = g.revisit(0);
        let expected = -0.5 * (2.0 * LN_2PI + (along * across).ln());
        assert_eq!(d2, 0.0);
        assert!((inc - expected).abs() < 1e-12);
    }

    /// docs/model.md 8.11: angles measured on arrival by slot `a` are the vertex's rotated
    /// by `a`; the right slot fits exactly, another slot of an asymmetric junction does not.
    #[test]
    fn junction_angles_are_compared_in_the_frame_of_slot_zero() {
        let o = options(None, Some(0.1), false);
        let shape = [1.0, 2.0, TWO_PI - 3.0];
        let layout = Layout::of(&o, 1);
        let stats = layout.fresh(&[0.0], 0, Some(&shape), None);
        let mut track = Track::default();
        for a in 0..3usize {
            let seen: Vec<f64> = (0..3).map(|i| shape[(i + a) % 3]).collect();
            let sensed = Sensed {
                junction_angles: Some(&seen),
                ..Sensed::default()
            };
            track.push(&o, 3, &sensed, STEP).unwrap();
        }
        for a in 0..3u32 {
            let g = StepGeometry::new(&o, &track, 1, a as usize).unwrap();
            let mut out = vec![0.0; JUNCTION_DEGREE_LIMIT as usize];
            for by in 0..3u32 {
                let (d2, _) = g.junction(&stats, 1, by, 3, &mut out);
                assert_eq!(
                    d2 < 1e-20,
                    by == a,
                    "measured at {a}, arrived by {by}: {d2}"
                );
            }
            assert_eq!(g.junction(&stats, 1, 0, 4, &mut out).0, f64::INFINITY);
        }
    }

    /// docs/model.md 8.13: at a cross, whose shape looks the same from every side, only
    /// the heading tells which slot the robot arrived by. A place discovered with heading
    /// `0.3` has its slot 0 at `0.3 + pi`; arriving with heading `0.3 + pi/2` is arriving by
    /// slot 1 (a quarter turn counter-clockwise), and the Kalman update is the hand one.
    /// The start's direction is unknown until its first revisit, which is not compared.
    #[test]
    fn the_heading_tells_the_slots_of_a_symmetric_junction_apart() {
        let (sh, sj) = (0.01, 0.1);
        let o = Options {
            heading: true,
            ..options(Some((0.1, sh)), Some(sj), false)
        };
        o.validate().unwrap();
        let cross = [PI / 2.0; 4];
        let mut track = Track::default();
        for (i, theta) in [0.0, 0.3, 0.3 + PI / 2.0].into_iter().enumerate() {
            let sensed = Sensed {
                odometry: Some([0.0, 0.0, theta]),
                distance: Some(10.0 * i as f64),
                junction_angles: Some(&cross),
            };
            track
                .push(&o, 4, &sensed, if i == 0 { START } else { STEP })
                .unwrap();
        }
        let layout = Layout::of(&o, 1);
        let place = layout.fresh(&[0.0], 1, Some(&cross), Some(0.3));
        assert_eq!(
            layout.heading_state(&place).unwrap(),
            [0.3 + PI - TWO_PI, 0.0]
        );
        let g = StepGeometry::new(&o, &track, 1, 2).unwrap();
        let mut out = [0.0; 2];
        for by in 0..4u32 {
            let (d2, inc) = g.heading(&place, by, 4, &mut out);
            if by == 1 {
                let (q, v) = (sh * sh * 10.0, 2.0 * sj * sj);
                assert!(d2 < 1e-20, "{d2}");
                assert!((out[1] - q * v / (q + v)).abs() < 1e-15, "{out:?}");
                assert_eq!(inc, -0.5 * d2);
            } else {
                assert!(d2 > 100.0, "arrived by {by}: {d2}");
            }
        }
        assert_eq!(g.heading(&place, 1, 3, &mut out).0, f64::INFINITY);
        let root = layout.fresh(&[0.0], 0, Some(&cross), Some(0.0));
        assert_eq!(layout.heading_state(&root).unwrap()[1], f64::INFINITY);
        assert_eq!(g.heading(&root, 3, 4, &mut out), (0.0, 0.0));
        assert_eq!(out[1], 2.0 * sj * sj);
        let without = Options {
            junction_sd: None,
            ..o.clone()
        };
        assert!(without.validate().is_err());
        for h in [0.0, 1e-200] {
            // No heading drift, or one whose square underflows (a perfect revisit: 0/0).
            let straight = Options {
                odometry_drift: Some((0.1, h)),
                ..o.clone()
            };
            assert!(straight.validate().is_err(), "{h}");
        }
    }

    /// docs/model.md 8.12 on 8.10 and 8.11: with outliers the odometry and junction
    /// increments are the mixture written out, of dimensions 2 and `deg - 1`, in both
    /// likelihoods; the layout hole is the mixture of the inlier's and the outlier's.
    #[test]
    fn geometry_increments_follow_the_outlier_mixture() {
        let (w, s) = (0.05f64, 10.0f64);
        let mixture = |d2: f64, d: f64| {
            ((1.0 - w) * (-0.5 * d2).exp() + w * s.powf(-d) * (-0.5 * d2 / (s * s)).exp()).ln()
        };
        for predictive in [false, true] {
            let plain = options(Some((0.1, 0.05)), Some(0.2), predictive);
            let robust = Options {
                outlier_rate: w,
                outlier_scale: s,
                layout_radius: Some(0.5),
                ..plain.clone()
            };
            let plain = Options {
                layout_radius: Some(0.5),
                ..plain
            };
            let shape = [1.0, 2.0, TWO_PI - 3.0];
            let seen = [1.6, 1.4, TWO_PI - 3.0];
            let mut track = Track::default();
            for (i, (x, angles)) in [(0.0, &shape), (3.0, &shape), (2.0, &seen)]
                .into_iter()
                .enumerate()
            {
                let sensed = Sensed {
                    odometry: Some([x, 0.0, 0.0]),
                    distance: Some(3.0 * i as f64),
                    junction_angles: Some(angles),
                };
                track.push(&plain, 3, &sensed, STEP).unwrap();
            }
            let layout = Layout::of(&plain, 1);
            let stats = layout.fresh(&[0.0], 0, Some(&shape), None);
            let (g0, g) = (
                StepGeometry::new(&plain, &track, 1, 2).unwrap(),
                StepGeometry::new(&robust, &track, 1, 2).unwrap(),
            );
            let (d2, inc0) = g0.revisit(0);
            let (d2w, inc) = g.revisit(0);
            assert_eq!(d2, d2w);
            assert!(d2 > 1.0, "{d2}");
            let expected = inc0 + 0.5 * d2 + mixture(d2, 2.0);
            assert!((inc - expected).abs() < 1e-12, "{inc} vs {expected}");
            let mut out = vec![0.0; JUNCTION_DEGREE_LIMIT as usize];
            let (j2, jinc0) = g0.junction(&stats, 1, 0, 3, &mut out);
            let (j2w, jinc) = g.junction(&stats, 1, 0, 3, &mut out);
            assert_eq!(j2, j2w);
            assert!(j2 > 1.0, "{j2}");
            let expected = jinc0 + 0.5 * j2 + mixture(j2, 2.0);
            assert!((jinc - expected).abs() < 1e-12, "{jinc} vs {expected}");
            // The layout term of a new place at time 2 against the place of time 0.
            let (r, cov) = g.residual(0);
            let hole = |scale: f64| {
                let m = [scale * cov[0] + 0.25, scale * cov[1], scale * cov[2] + 0.25];
                let (q, det) = quadratic(r, m);
                0.25 / det.sqrt() * (-0.5 * q).exp()
            };
            let base = g0.new_vertex(0.0, std::iter::empty());
            let lambda = g.new_vertex(0.0, std::iter::once(&stats[..])) - base;
            let expected = (1.0 - ((1.0 - w) * hole(1.0) + w * hole(s * s))).ln();
            assert!((lambda - expected).abs() < 1e-12, "{lambda} vs {expected}");
            let lambda0 = g0.new_vertex(0.0, std::iter::once(&stats[..])) - base;
            assert!((lambda0 - (1.0 - hole(1.0)).ln()).abs() < 1e-12);
        }
    }

    #[test]
    fn inputs_are_checked_with_the_arguments_name() {
        let o = options(Some((0.1, 0.0)), Some(0.1), false);
        let mut track = Track::default();
        let angles = [TWO_PI];
        let start = Sensed {
            odometry: Some([0.0; 3]),
            distance: None,
            junction_angles: Some(&angles),
        };
        track.push(&o, 1, &start, START).unwrap();
        let err = |sensed: Sensed<'_>, degree| {
            let before = track.clone();
            let mut t = track.clone();
            let e = t.push(&o, degree, &sensed, STEP).unwrap_err().to_string();
            assert_eq!(t, before, "unchanged on error");
            e
        };
        let same = Sensed {
            distance: Some(0.0),
            ..start
        };
        assert!(err(same, 1).starts_with("distance: must increase"));
        assert!(err(start, 1).starts_with("distance: must be given"));
        let wrong = [1.0, 2.0];
        let bad = Sensed {
            distance: Some(1.0),
            junction_angles: Some(&wrong),
            ..start
        };
        assert!(err(bad, 2).starts_with("junction_angles: must sum"));
        let nine = [TWO_PI / 9.0; 9];
        let many = Sensed {
            junction_angles: Some(&nine),
            ..bad
        };
        assert!(err(many, 9).starts_with("degree: with junction_sd"));
    }
}
