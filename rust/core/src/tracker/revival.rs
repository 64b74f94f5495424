//! Revival (docs/beyond-the-paper.md): the dormant set of branches the risky tests
//! dropped, revived when a step loses every leaf or when its best leaf's fit collapses,
//! and replayed to the current step.

use super::expand::Child;
use super::select::select;
use super::{Failure, Lost, Passed, StepReport, Tracker};
use crate::error::{Error, Result};
use crate::options::OnLimit;
use crate::scoring::{dormant_rank, log_normalise, MapPrior};
use crate::tree::{ChildSpec, NodeId};

/// A branch a risky test dropped, kept for revival.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dormant {
    pub(crate) node: NodeId,
    /// The step it was dropped at (the node is a child of that step).
    pub(crate) step: usize,
    /// Its log-posterior, normalised with its step's normaliser.
    pub(crate) score: f64,
}

/// A child dropped by a risky test, with its score at the step it was dropped.
pub(super) struct Candidate {
    pub(super) spec: ChildSpec,
    pub(super) means: Vec<f64>,
    pub(super) score: f64,
    pub(super) pos: u64,
}

impl Candidate {
    pub(super) fn of_child(child: &Child, means: &[f64], score: f64) -> Self {
        Candidate {
            spec: child.spec.clone(),
            means: means.to_vec(),
            score,
            pos: child.pos,
        }
    }
}

impl Tracker {
    /// `report`'s step, completed, with the collapse revival when its best leaf's fit
    /// collapsed (docs/beyond-the-paper.md); abandoned (the step as it completed) when a
    /// replay pass fails otherwise than by losing its leaves.
    pub(super) fn unless_collapsed(
        &mut self,
        Passed { report, best_gain }: Passed,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> StepReport {
        let Some(c) = self.options.collapse else {
            return report;
        };
        if self.dormant.is_empty() || best_gain >= -c {
            return report;
        }
        let before = self.clone();
        match self.revive_all(report, interrupted) {
            Ok(r) => r,
            Err(_) => {
                *self = before;
                report
            }
        }
    }

    /// Replay the whole dormant set to the current step and add its leaves to the step's:
    /// both are scored together, limited and normalised (as `select` says).
    fn revive_all(
        &mut self,
        mut report: StepReport,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<StepReport> {
        let k = self.k;
        let dormant = std::mem::take(&mut self.dormant);
        let own = std::mem::take(&mut self.leaves);
        self.log_post.clear();
        let passes = self.replay(&dormant, interrupted)?;
        let at_k = dormant.iter().filter(|d| d.step == k).map(|d| d.node);
        let replayed = std::mem::take(&mut self.leaves);
        let leaves: Vec<NodeId> = own.into_iter().chain(replayed).chain(at_k).collect();
        let prior = MapPrior::new(self.options.prior, k);
        let scores: Vec<f64> = leaves
            .iter()
            .map(|&l| {
                let n = self.tree.node(l);
                prior.score(n.log_lik, n.extent.vertices, n.log_arrival)
            })
            .collect();
        let posts = log_normalise(&scores).expect("the best leaf has a finite log");
        let limit = self.options.max_hypotheses.map(|m| (m, OnLimit::KeepBest));
        let tree = &mut self.tree;
        let cut = |leaf, _, verdict| {
            tree.release(leaf, true);
            report.count(verdict, 1);
        };
        let room = leaves.len();
        let (leaves, posts) = select(leaves.into_iter().zip(posts), room, true, None, limit, cut)
            .expect("keeping the best never fails");
        report.revivals += dormant.len() as u64;
        report.replayed += passes;
        report.leaves = leaves.len() as u64;
        self.set_leaves(leaves, posts);
        Ok(report)
    }

    /// Replay the `dormant` branches to the current step, each from the step after the one
    /// it was dropped at, joining the leaves replayed so far; they end as the current
    /// leaves. Returns the passes run.
    fn replay(
        &mut self,
        dormant: &[Dormant],
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<u64> {
        let k = self.k;
        let j0 = dormant.iter().map(|d| d.step).min().unwrap_or(k);
        let mut passes = 0u64;
        for i in j0..k {
            let joining = dormant.iter().filter(|d| d.step == i).map(|d| d.node);
            self.leaves.extend(joining);
            if self.leaves.is_empty() {
                continue;
            }
            self.log_post = vec![0.0; self.leaves.len()];
            self.k = i;
            passes += 1;
            match self.pass(interrupted) {
                Ok(_) => {}
                Err(Failure::Lost(_)) => self.abandon_leaves(),
                Err(Failure::Error(e)) => return Err(e),
            }
        }
        self.k = k;
        Ok(passes)
    }

    /// Revive dormant branches and replay from them until step `target` has leaves.
    pub(super) fn revive(
        &mut self,
        mut lost: Lost,
        target: usize,
        budget: usize,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<StepReport> {
        let mut revivals = 0u64;
        let mut replayed = 0u64;
        loop {
            let mut last = lost.report;
            self.abandon_leaves();
            if self.dormant.is_empty() || revivals == budget as u64 {
                return Err(at_step(lost.error, target));
            }
            let d = self.dormant.remove(0);
            revivals += 1;
            self.leaves = vec![d.node];
            self.log_post = vec![0.0];
            self.k = d.step;
            let mut failed = None;
            while self.k < target {
                replayed += 1;
                match self.pass(interrupted) {
                    Ok(done) => last = done.report,
                    Err(Failure::Error(e)) => return Err(e),
                    Err(Failure::Lost(again)) => {
                        failed = Some(again);
                        break;
                    }
                }
            }
            match failed {
                Some(again) => lost = *again,
                None => {
                    last.step = target;
                    last.revivals = revivals;
                    last.replayed = replayed;
                    last.leaves = self.leaves.len() as u64;
                    return Ok(last);
                }
            }
        }
    }

    /// Retire the current leaves ([`crate::tree::Tree::retire_leaf`]): the leaves of a new
    /// pass, or of a revival, replace them.
    pub(super) fn abandon_leaves(&mut self) {
        for &leaf in &self.leaves {
            self.tree.retire_leaf(leaf);
        }
        self.leaves.clear();
        self.log_post.clear();
    }

    /// Merge the candidates dropped at step `step` (in child order) into the dormant set,
    /// keep the best `revival` of all, and write the new ones that stay into the tree.
    pub(super) fn admit(&mut self, candidates: Vec<Candidate>, step: usize) {
        let Some(budget) = self.options.revival else {
            return;
        };
        if candidates.is_empty() {
            return;
        }
        // Existing entries first: a stable sort then ranks ties by the order of dropping.
        let mut all: Vec<(f64, Option<Dormant>, Option<Candidate>)> = self
            .dormant
            .drain(..)
            .map(|d| (d.score, Some(d), None))
            .chain(candidates.into_iter().map(|c| (c.score, None, Some(c))))
            .collect();
        all.sort_by(|a, b| dormant_rank(b.0).total_cmp(&dormant_rank(a.0)));
        let mut kept = Vec::with_capacity(budget.min(all.len()));
        let mut evicted = Vec::new();
        for (j, (score, old, new)) in all.into_iter().enumerate() {
            match (old, new, j < budget) {
                (Some(d), _, true) => kept.push(d),
                (Some(d), _, false) => evicted.push(d.node),
                (None, Some(c), true) => {
                    let node = self.tree.add_child(c.spec, &c.means);
                    kept.push(Dormant { node, step, score });
                }
                _ => {}
            }
        }
        for node in evicted {
            self.tree.release(node, true);
        }
        self.dormant = kept;
    }
}

/// The error of a revival that failed, as the loss of step `target` (the step the caller
/// asked for; the tracker is left before it), naming the replayed step that failed last.
fn at_step(error: Error, target: usize) -> Error {
    match error {
        Error::TrackingLost { step, reason } if step != target => Error::TrackingLost {
            step: target,
            reason: format!("replaying step {step}, {reason}"),
        },
        e => e,
    }
}
