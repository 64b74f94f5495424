//! The serial half of a pass: the children's posteriors (MODEL.md 5), the posterior test
//! (4.4), the limit and the renormalisation ([`select`], shared with the collapse
//! revival), and the commit of the survivors into the tree.

use super::expand::{Child, ChildBatch};
use super::prune::{Tests, Verdict};
use super::revival::Candidate;
use super::{Failure, Lost, Passed, StepReport, Tracker};
use crate::error::Error;
use crate::options::OnLimit;
use crate::scoring::{log_normalise, Normaliser};
use crate::tree::NodeId;

/// The normaliser of a pass's scores (MODEL.md 5: log L - N log k, normalised over every
/// child that passed tests 1-3, including those already known to fail test 4; summed in
/// leaf order) from the batches' terms and the largest score ([`Tracker::exponentiate`]),
/// or why there is none.
fn normaliser(batches: &[&ChildBatch], max: Option<f64>) -> Result<Normaliser, &'static str> {
    if batches.iter().all(|b| b.scores.is_empty()) {
        return Err("every child failed the degree, gate or planarity test");
    }
    let max = max.ok_or("every hypothesis has zero likelihood")?;
    let terms = batches.iter().flat_map(|b| b.scores.iter().copied());
    Ok(Normaliser::with_terms(max, terms))
}

/// What survives a selection: the kept items in their order, with their log-posteriors
/// normalised over them.
pub(super) type Selected<T> = (Vec<T>, Vec<f64>);

/// The selection of a step's hypotheses, in their order, with their log-posteriors: the
/// posterior test and bounded-mass pruning when `posterior` is given, then the limit, then
/// renormalisation when anything was removed or, unless `complete`, the log-posteriors
/// were normalised over a set larger than `items`. `room` is how many items may come,
/// reserved up front (a large step's survivors would otherwise be copied at every
/// doubling). Every removed item is handed to `reject` with its log-posterior and
/// verdict, in order; `Err((n, max))` when `n > max` items passed the posterior test and
/// the limit says raise.
///
/// The two callers differ on purpose, and only here. A pass selects its children with its
/// `on_limit`, and what it removes become revival candidates. The collapse revival
/// (`revival`) selects the step's leaves merged with the replayed ones without a posterior
/// test (each passed its own pass's), always keeps the best (it adds to a step that already
/// completed, so it never fails it), and releases the leaves it cuts rather than keeping
/// them dormant.
pub(super) fn select<T: Copy>(
    items: impl Iterator<Item = (T, f64)>,
    room: usize,
    complete: bool,
    posterior: Option<&Tests>,
    limit: Option<(usize, OnLimit)>,
    mut reject: impl FnMut(T, f64, Verdict),
) -> Result<Selected<T>, (usize, usize)> {
    let mut kept = Vec::with_capacity(room);
    let mut posts = Vec::with_capacity(room);
    let mut renormalise = !complete;
    // Internal iteration: a pass's children come flattened from its batches.
    items.for_each(|(item, p)| {
        let verdict = posterior.map_or(Verdict::Kept, |t| t.posterior(p));
        if verdict == Verdict::Kept {
            kept.push(item);
            posts.push(p);
        } else {
            renormalise = true;
            reject(item, p, verdict);
        }
    });
    if kept.is_empty() {
        return Ok((kept, posts));
    }
    if let Some(eps) = posterior.map(|t| t.prune_mass).filter(|&e| e > 0.0) {
        let drop = least_probable(&posts, eps);
        if drop.iter().any(|&d| d) {
            let (mut rest, mut rest_posts) = (Vec::new(), Vec::new());
            for ((item, p), drop) in kept.into_iter().zip(posts).zip(drop) {
                if drop {
                    reject(item, p, Verdict::Mass);
                } else {
                    rest.push(item);
                    rest_posts.push(p);
                }
            }
            (kept, posts, renormalise) = (rest, rest_posts, true);
        }
    }
    if let Some((max, on_limit)) = limit.filter(|&(max, _)| kept.len() > max) {
        if on_limit == OnLimit::Raise {
            return Err((kept.len(), max));
        }
        let keep = keep_best(&posts, max);
        let (mut best, mut best_posts) = (Vec::with_capacity(max), Vec::with_capacity(max));
        for ((item, p), keep) in kept.into_iter().zip(posts).zip(keep) {
            if keep {
                best.push(item);
                best_posts.push(p);
            } else {
                reject(item, p, Verdict::Limit);
            }
        }
        (kept, posts, renormalise) = (best, best_posts, true);
    }
    if renormalise {
        posts = log_normalise(&posts).expect("the best survivor has a finite log");
    }
    Ok((kept, posts))
}

/// Which of `posts` bounded-mass pruning drops (docs/model.md 8.8): the least probable
/// (ties: the later first) while their mass, renormalised over `posts`, stays at most
/// `eps`. Summed in that order, so the choice does not depend on the thread count.
fn least_probable(posts: &[f64], eps: f64) -> Vec<bool> {
    let mut drop = vec![false; posts.len()];
    let Some(n) = Normaliser::of(|| posts.iter().copied()) else {
        return drop;
    };
    let mut mass = 0.0;
    for i in ranked(posts).into_iter().rev() {
        mass += n.log_posterior(posts[i]).exp();
        if mass > eps {
            break;
        }
        drop[i] = true;
    }
    drop
}

/// Indices of `posts`, most probable first; ties keep their order.
pub(super) fn ranked(posts: &[f64]) -> Vec<usize> {
    ranked_top(posts, posts.len())
}

/// The `top` first of [`ranked`]: a selection, then a sort of those alone, so that the
/// limit and `hypotheses(top)` cost linear time in the leaves rather than a full sort.
/// Ties broken by index make the order total, so this is exactly `ranked`'s prefix.
pub(super) fn ranked_top(posts: &[f64], top: usize) -> Vec<usize> {
    let by_rank = |a: &usize, b: &usize| posts[*b].total_cmp(&posts[*a]).then(a.cmp(b));
    let mut order: Vec<usize> = (0..posts.len()).collect();
    let top = top.min(order.len());
    if top < order.len() {
        if top == 0 {
            return Vec::new();
        }
        order.select_nth_unstable_by(top - 1, by_rank);
        order.truncate(top);
    }
    order.sort_unstable_by(by_rank);
    order
}

/// Which of `posts` are among the `max` most probable; ties rank in order.
fn keep_best(posts: &[f64], max: usize) -> Vec<bool> {
    let mut keep = vec![false; posts.len()];
    for i in ranked_top(posts, max) {
        keep[i] = true;
    }
    keep
}

impl Tracker {
    /// The serial half of a pass: normalise the children's scores (their terms taken by
    /// [`Tracker::exponentiate`], the largest `max`), select the survivors,
    /// and write them and the kept dormant branches into the tree.
    pub(super) fn settle(
        &mut self,
        k: usize,
        tests: &Tests,
        batches: &[&ChildBatch],
        max: Option<f64>,
    ) -> std::result::Result<Passed, Failure> {
        let mut report = StepReport {
            step: k,
            ..StepReport::default()
        };
        for b in batches {
            report.add_counts(&b.report);
        }
        // A failed pass keeps nothing: its children have no normaliser to be scored with.
        let lost = |reason: &str, report| {
            let error = Error::TrackingLost {
                step: k,
                reason: reason.to_string(),
            };
            Failure::Lost(Box::new(Lost { error, report }))
        };
        let normaliser = match normaliser(batches, max) {
            Ok(n) => n,
            Err(reason) => return Err(lost(reason, report)),
        };
        let mut candidates = Vec::new();
        let selected =
            self.select_children(batches, normaliser, tests, &mut report, &mut candidates);
        let (survivors, posts) = match selected {
            Ok(s) if s.0.is_empty() => {
                return Err(lost("the posterior test removed every hypothesis", report));
            }
            Ok(s) => s,
            Err((leaves, max)) => {
                let error = Error::LimitExceeded {
                    step: k,
                    leaves,
                    max,
                };
                return Err(Failure::Error(error));
            }
        };
        // Nothing below can fail.
        let (leaves, best_gain) = self.commit(k, batches, &survivors, candidates);
        report.leaves = leaves.len() as u64;
        self.set_leaves(leaves, posts);
        self.k = k;
        Ok(Passed { report, best_gain })
    }

    /// The children of a pass that [`select`] keeps, as (batch, index in it), with their
    /// log-posteriors. Those it removes are counted in `report` and, with revival, join
    /// the children the expansion set aside as `candidates`.
    fn select_children(
        &self,
        batches: &[&ChildBatch],
        normaliser: Normaliser,
        tests: &Tests,
        report: &mut StepReport,
        candidates: &mut Vec<Candidate>,
    ) -> Result<Selected<(usize, usize)>, (usize, usize)> {
        let stride = self.d_e.unwrap_or(0) + self.layout().width();
        let revival = self.options.revival.is_some();
        if revival {
            for (child, means) in batches.iter().flat_map(|b| &b.spare) {
                let p = normaliser.log_posterior(child.score);
                candidates.push(Candidate::of_child(child, means, p));
            }
        }
        let children = batches.iter().enumerate().flat_map(|(bi, b)| {
            let posterior =
                move |(i, c): (usize, &Child)| ((bi, i), normaliser.log_posterior(c.score));
            b.children.iter().enumerate().map(posterior)
        });
        // The expansion built only children that may pass the posterior test.
        let scored: usize = batches.iter().map(|b| b.scores.len()).sum();
        let built: usize = batches.iter().map(|b| b.children.len()).sum();
        let limit = self
            .options
            .max_hypotheses
            .map(|m| (m, self.options.on_limit));
        let reject = |(bi, i): (usize, usize), p, verdict| {
            report.count(verdict, 1);
            if revival {
                let b: &ChildBatch = batches[bi];
                candidates.push(Candidate::of_child(
                    &b.children[i],
                    b.means_of(i, stride),
                    p,
                ));
            }
        };
        select(children, built, built == scored, Some(tests), limit, reject)
    }

    /// Write the candidates into the dormant set and the survivors into the tree, and
    /// retire the old leaves left without survivors. Returns the new leaves and their best
    /// log-likelihood gain.
    fn commit(
        &mut self,
        k: usize,
        batches: &[&ChildBatch],
        survivors: &[(usize, usize)],
        mut candidates: Vec<Candidate>,
    ) -> (Vec<NodeId>, f64) {
        let stride = self.d_e.unwrap_or(0) + self.layout().width();
        candidates.sort_by_key(|c| c.pos);
        // Dormant children first, so that a leaf's live children are known before its
        // survivors are written.
        self.admit(candidates, k);
        let mut leaves = Vec::with_capacity(survivors.len());
        let mut best_gain = f64::NEG_INFINITY;
        let child = |&(bi, i): &(usize, usize)| {
            let b = batches[bi];
            (&b.children[i], b.means_of(i, stride))
        };
        let mut rest = survivors;
        let mut childless = Vec::new();
        // The survivors run in leaf order, each leaf's children together.
        for leaf in std::mem::take(&mut self.leaves) {
            let n = rest
                .iter()
                .take_while(|&&(bi, i)| batches[bi].children[i].spec.parent == leaf)
                .count();
            let (own, later) = rest.split_at(n);
            rest = later;
            for (c, means) in own.iter().map(child) {
                best_gain = best_gain.max(c.spec.log_lik - self.tree.node(leaf).log_lik);
                // A leaf with one child and no other becomes that child, in place: what
                // folding the leaf into a child node of its own would leave.
                leaves.push(if n == 1 && self.tree.node(leaf).live_children() == 0 {
                    self.tree.replace_leaf(c.spec.clone(), means)
                } else {
                    self.tree.add_child(c.spec.clone(), means)
                });
            }
            if n == 0 {
                childless.push(leaf);
            }
        }
        assert!(
            rest.is_empty(),
            "every survivor's parent is a leaf, in leaf order"
        );
        // Retired after the children are written, so that the children take the free slots
        // in tree order rather than each the one a retired leaf just left.
        self.leaves = childless;
        self.abandon_leaves();
        (leaves, best_gain)
    }

    /// Make `leaves` (in tree order, with their log-posteriors) the current leaves, and fold
    /// the nodes left with one child.
    pub(super) fn set_leaves(&mut self, leaves: Vec<NodeId>, log_post: Vec<f64>) {
        self.tree.fold_singles();
        self.leaves = leaves;
        self.log_post = log_post;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Noise, Options};

    fn tests(tau: f64) -> Tests {
        let noise = || Noise::isotropic("n", 1.0).unwrap();
        let options = Options {
            posterior_threshold: tau,
            ..Options::new(noise(), noise())
        };
        Tests::new(&options, 3)
    }

    fn logs(ps: &[f64]) -> Vec<(usize, f64)> {
        ps.iter().map(|p| p.ln()).enumerate().collect()
    }

    /// The selection's prefix is the stable full sort's, ties in index order, for every
    /// length: what the limit and `hypotheses(top)` returned before they selected.
    #[test]
    fn the_top_ranks_are_the_full_sorts_prefix() {
        let mut rng = crate::test_rng::Lcg::new(12345);
        let mut next = || (rng.next_u64() >> 33) as usize;
        let values = [f64::NEG_INFINITY, -3.0, -1.0, -1.0, 0.0];
        for n in [0, 1, 2, 7, 100, 1000] {
            let posts: Vec<f64> = (0..n).map(|_| values[next() % values.len()]).collect();
            let mut stable: Vec<usize> = (0..n).collect();
            stable.sort_by(|&a, &b| posts[b].total_cmp(&posts[a]));
            for top in [0, 1, 2, n / 3, n.saturating_sub(1), n, n + 5] {
                let want = &stable[..top.min(n)];
                assert_eq!(ranked_top(&posts, top), want, "n {n} top {top}");
            }
        }
    }

    #[test]
    fn the_limit_keeps_the_most_probable_ties_first_come_and_renormalises() {
        let mut cut = Vec::new();
        let items = logs(&[0.2, 0.3, 0.2, 0.1, 0.2]).into_iter();
        let limit = Some((3, OnLimit::KeepBest));
        let (kept, posts) =
            select(items, 0, true, None, limit, |i, _, v| cut.push((i, v))).unwrap();
        // 0.3, then the first two of the three tied at 0.2.
        assert_eq!(kept, [0, 1, 2]);
        assert_eq!(cut, [(3, Verdict::Limit), (4, Verdict::Limit)]);
        let expected = [2.0 / 7.0, 3.0 / 7.0, 2.0 / 7.0];
        for (p, e) in posts.iter().zip(expected) {
            assert!((p.exp() - e).abs() < 1e-15, "{posts:?}");
        }
    }

    #[test]
    fn the_posterior_test_comes_before_the_limit_which_may_raise() {
        let mut cut = Vec::new();
        let items = logs(&[0.4, 0.05, 0.3, 0.25]).into_iter();
        let limit = Some((2, OnLimit::Raise));
        let result = select(items, 0, true, Some(&tests(0.1)), limit, |i, _, v| {
            cut.push((i, v))
        });
        // Three pass the test (0.05 < 0.1 fails it), more than the two allowed.
        assert_eq!(result, Err((3, 2)));
        assert_eq!(cut, [(1, Verdict::Posterior)]);
    }

    #[test]
    fn only_a_changed_set_is_renormalised() {
        let items = logs(&[0.3, 0.7]);
        let never = |_, _, _| panic!("nothing fails");
        // Nothing removed from logs normalised over exactly these items: the bits stay.
        let (_, same) = select(
            items.clone().into_iter(),
            2,
            true,
            Some(&tests(0.1)),
            None,
            never,
        )
        .unwrap();
        assert_eq!(same, [0.3f64.ln(), 0.7f64.ln()]);
        // Normalised over a larger set (`complete` false): renormalised over these.
        let half = logs(&[0.1, 0.1]).into_iter();
        let (_, renormalised) = select(half, 0, false, None, None, never).unwrap();
        assert_eq!(renormalised, [0.5f64.ln(), 0.5f64.ln()]);
    }
}
