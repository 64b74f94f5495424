//! The serial half of a pass: the posterior test (MODEL.md 4.4), the limit and the
//! renormalisation, and the commit of the survivors into the tree.

use super::revival::Candidate;
use super::{ChildBatch, Failure, Lost, Passed, StepReport, Tracker};
use crate::error::Error;
use crate::options::OnLimit;
use crate::scoring::{Normaliser, StepModel};
use crate::tree::NodeId;

impl Tracker {
    /// The serial half of a pass: normalise, apply the posterior test and the limit, and
    /// write the survivors and the kept dormant branches into the tree.
    pub(super) fn settle(
        &mut self,
        k: usize,
        model: &StepModel,
        batches: &[&ChildBatch],
    ) -> std::result::Result<Passed, Failure> {
        let mut report = StepReport {
            step: k,
            ..StepReport::default()
        };
        for b in batches {
            report.add_counts(&b.report);
        }
        let stride = self.d_e.unwrap_or(0) + self.d_v;
        let revival = self.options.revival.is_some();
        let lost = |reason: &str| Error::TrackingLost {
            step: k,
            reason: reason.to_string(),
        };
        // Posterior (MODEL.md 5): log L - N log k, normalised over every child that passed
        // tests 1-3, including those already known to fail test 4; summed in leaf order.
        let scored: usize = batches.iter().map(|b| b.scores.len()).sum();
        // A failed pass keeps nothing: its children have no normaliser to be scored with.
        let failure = |error: Error, report| Failure::Lost(Box::new(Lost { error, report }));
        if scored == 0 {
            return Err(failure(
                lost("every child failed the degree, gate or planarity test"),
                report,
            ));
        }
        let Some(normaliser) =
            Normaliser::of(|| batches.iter().flat_map(|b| b.scores.iter().copied()))
        else {
            return Err(failure(
                lost("every hypothesis has zero likelihood"),
                report,
            ));
        };
        let normalise = |score: f64| normaliser.log_posterior(score);
        // Every child as (batch, index in it), survivors and candidates for dormancy.
        let mut survivors: Vec<(usize, usize)> = Vec::new();
        let mut posts = Vec::new();
        let mut candidates: Vec<Candidate> = Vec::new();
        for (bi, b) in batches.iter().enumerate() {
            for (i, child) in b.children.iter().enumerate() {
                let p = normalise(child.score);
                if p >= model.ln_tau {
                    survivors.push((bi, i));
                    posts.push(p);
                } else if revival {
                    candidates.push(Candidate::of_child(
                        child,
                        &b.means[i * stride..(i + 1) * stride],
                        p,
                    ));
                }
            }
            if revival {
                for (child, means) in &b.spare {
                    candidates.push(Candidate::of_child(child, means, normalise(child.score)));
                }
            }
        }
        report.pruned_posterior = (scored - survivors.len()) as u64;
        if survivors.is_empty() {
            return Err(failure(
                lost("the posterior test removed every hypothesis"),
                report,
            ));
        }
        if let Some(max_h) = self.options.max_hypotheses.filter(|&m| survivors.len() > m) {
            if self.options.on_limit == OnLimit::Raise {
                return Err(Failure::Error(Error::LimitExceeded {
                    step: k,
                    leaves: survivors.len(),
                    max: max_h,
                }));
            }
            let keep = keep_best(&posts, max_h);
            let mut kept = Vec::with_capacity(max_h);
            let mut kept_posts = Vec::with_capacity(max_h);
            for (j, (&(bi, i), &p)) in survivors.iter().zip(&posts).enumerate() {
                if keep[j] {
                    kept.push((bi, i));
                    kept_posts.push(p);
                } else if revival {
                    let child = &batches[bi].children[i];
                    let means = &batches[bi].means[i * stride..(i + 1) * stride];
                    candidates.push(Candidate::of_child(child, means, p));
                }
            }
            report.pruned_limit = (survivors.len() - kept.len()) as u64;
            survivors = kept;
            posts = kept_posts;
            posts = log_normalise_posts(&posts);
        } else if report.pruned_posterior > 0 {
            posts = log_normalise_posts(&posts);
        }

        // Commit: nothing below can fail.
        let mut leaves = Vec::with_capacity(survivors.len());
        let mut best_gain = f64::NEG_INFINITY;
        for &(bi, i) in &survivors {
            let b = &batches[bi];
            let child = &b.children[i];
            let gain = child.spec.log_lik - self.tree.node(child.spec.parent).log_lik;
            best_gain = best_gain.max(gain);
            leaves.push(
                self.tree
                    .add_child(child.spec.clone(), &b.means[i * stride..(i + 1) * stride]),
            );
        }
        candidates.sort_by_key(|c| c.pos);
        self.admit(candidates, k);
        for &old in &self.leaves {
            if self.tree.node(old).live_children() == 0 {
                self.tree.release(old, true);
            }
        }
        let dormant: Vec<NodeId> = self.dormant.iter().map(|d| d.node).collect();
        self.tree.fold_chains(leaves.iter().copied().chain(dormant));
        report.leaves = leaves.len() as u64;
        self.leaves = leaves;
        self.log_post = posts;
        self.k = k;
        Ok(Passed { report, best_gain })
    }
}

pub(super) fn log_normalise_posts(posts: &[f64]) -> Vec<f64> {
    crate::scoring::log_normalise(posts).expect("the best survivor has a finite log")
}

/// Which of the leaves (tree order) are among the `max` most probable; ties rank in tree
/// order.
pub(super) fn keep_best(posts: &[f64], max: usize) -> Vec<bool> {
    let mut order: Vec<usize> = (0..posts.len()).collect();
    order.sort_by(|&a, &b| posts[b].total_cmp(&posts[a]));
    let mut keep = vec![false; posts.len()];
    for &i in &order[..max] {
        keep[i] = true;
    }
    keep
}
