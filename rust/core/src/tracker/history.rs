//! Every step's measurements: for replays after a revival, and for fitted priors.

use crate::geometry::Track;
use crate::scoring::Moments;

/// Measurements of one step, validated.
#[derive(Clone, Copy)]
pub(super) struct Inputs<'a> {
    pub(super) u: i64,
    pub(super) degree: u32,
    pub(super) z_e: &'a [f64],
    pub(super) z_v: &'a [f64],
}

/// Every step's measurements.
#[derive(Debug, Clone, Default)]
pub(crate) struct History {
    pub(crate) z_v0: Vec<f64>,
    pub(crate) us: Vec<i64>,
    pub(crate) degrees: Vec<u32>,
    /// Row-major, one row per step.
    pub(crate) z_e: Vec<f64>,
    pub(crate) z_v: Vec<f64>,
    /// `edge_moments[k]`: of `z_e` of steps `1..=k`; `vertex_moments[k]`: of `z_v0` and
    /// `z_v` of steps `1..=k`. Kept only when a prior is fitted.
    pub(crate) edge_moments: Vec<Moments>,
    pub(crate) vertex_moments: Vec<Moments>,
    /// The start's degree (0 when a version 3 checkpoint, which does not record it, was
    /// read: only the geometry's checkpoints need it).
    pub(crate) initial_degree: u32,
    /// What times `0..=k` sensed for odometry and junction shape (docs/model.md 8.10,
    /// 8.11); empty when both are off.
    pub(crate) track: Track,
}

impl History {
    /// The history before the first step.
    pub(crate) fn new(z_v0: &[f64], fit: bool) -> Self {
        let mut history = History {
            z_v0: z_v0.to_vec(),
            ..History::default()
        };
        if fit {
            history
                .vertex_moments
                .push(Moments::new(z_v0.len()).with(z_v0));
        }
        history
    }

    pub(crate) fn len(&self) -> usize {
        self.us.len()
    }

    /// Rebuild the moments of fitted priors from the rows (checkpoints do not hold them).
    pub(crate) fn refit(&mut self, d_e: usize, d_v: usize) {
        let fresh = History::new(&self.z_v0, true);
        let mut rows = std::mem::replace(self, fresh);
        self.track = std::mem::take(&mut rows.track);
        self.initial_degree = rows.initial_degree;
        for i in 1..=rows.len() {
            self.push(&rows.inputs(i, d_e, d_v), true);
        }
    }

    /// Inputs of step `k` (1-based).
    pub(super) fn inputs(&self, k: usize, d_e: usize, d_v: usize) -> Inputs<'_> {
        let i = k - 1;
        Inputs {
            u: self.us[i],
            degree: self.degrees[i],
            z_e: &self.z_e[i * d_e..(i + 1) * d_e],
            z_v: &self.z_v[i * d_v..(i + 1) * d_v],
        }
    }

    /// Append a step's inputs, and with `fit` the moments they bring.
    pub(super) fn push(&mut self, inp: &Inputs<'_>, fit: bool) {
        self.us.push(inp.u);
        self.degrees.push(inp.degree);
        self.z_e.extend_from_slice(inp.z_e);
        self.z_v.extend_from_slice(inp.z_v);
        if fit {
            if self.edge_moments.is_empty() {
                self.edge_moments.push(Moments::new(inp.z_e.len()));
            }
            let e = self
                .edge_moments
                .last()
                .expect("pushed above")
                .with(inp.z_e);
            let v = self
                .vertex_moments
                .last()
                .expect("starts with z_v0")
                .with(inp.z_v);
            self.edge_moments.push(e);
            self.vertex_moments.push(v);
        }
    }

    /// Take the last step's inputs back (the step failed), its sensed geometry too.
    pub(super) fn pop(&mut self, d_e: usize, d_v: usize) {
        self.track.pop();
        self.us.pop();
        self.degrees.pop();
        self.z_e.truncate(self.z_e.len() - d_e);
        self.z_v.truncate(self.z_v.len() - d_v);
        self.vertex_moments.truncate(self.us.len() + 1);
        self.edge_moments.truncate(self.us.len() + 1);
        if self.us.is_empty() {
            self.edge_moments.clear();
        }
    }
}
