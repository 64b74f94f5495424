//! What a checkpoint that parsed must also satisfy to be a tracker. A file that passed its
//! checksum but was not written by `to_bytes` could otherwise make later steps index
//! outside a map: every node's change must fit its parent's map, the leaves and dormant
//! branches must be the tree's childless nodes, the history must hold measurements the
//! tracker accepts, and every leaf must materialise as a map.

use crate::map::{Extent, UNEXPLORED};
use crate::options::MAX_DEGREE;
use crate::tracker::{Dormant, History, Tracker};
use crate::tree::{Change, Cursor, DeltaRef, NodeId, Tree};

type Check = std::result::Result<(), &'static str>;

/// A fresh node's change must fit its parent's map and its own size.
pub(super) fn check_fresh(change: &Change, ext: Extent, parent: Extent) -> Check {
    let ok = match *change {
        Change::Move {
            edge,
            edge_count,
            vertex_count,
        } => edge < parent.edges && edge_count >= 2 && vertex_count >= 2 && ext == parent,
        Change::NewVertex { slot, degree } => {
            slot < parent.slots
                && degree_fits(degree)
                && ext.vertices == parent.vertices + 1
                && ext.edges == parent.edges + 1
                && Some(ext.slots) == parent.slots.checked_add(degree)
        }
        Change::Closure {
            slot,
            twin,
            vertex_count,
        } => {
            vertex_count >= 2
                && slot < parent.slots
                && twin < parent.slots
                && slot != twin
                && ext.vertices == parent.vertices
                && ext.edges == parent.edges + 1
                && ext.slots == parent.slots
        }
        Change::Merged(_) => true,
    };
    ok.then_some(())
        .ok_or("a node's change does not fit its parent's map")
}

/// A degree a step accepts. Beyond it a crafted file could ask the loader for tables no
/// tracker builds (an allocation failure aborts; it is not caught as a damaged file).
fn degree_fits(degree: u32) -> bool {
    degree >= 1 && i64::from(degree) <= MAX_DEGREE
}

/// A merged delta's ids must lie in its node's map, and the vertices it makes must have
/// degrees a step accepts.
pub(super) fn check_delta(d: &DeltaRef<'_>, ext: Extent) -> Check {
    let vertices_ok = d.vertices().all(|v| {
        v.x < ext.vertices
            && v.count >= 1
            && ((v.degree == 0 && v.offset == 0)
                || (degree_fits(v.degree)
                    && v.offset
                        .checked_add(v.degree)
                        .is_some_and(|end| end <= ext.slots)))
    });
    let slots_ok = d
        .slots()
        .all(|s| s.s < ext.slots && s.twin < ext.slots && s.edge < ext.edges);
    let edges_ok = d.edges().all(|e| {
        e.e < ext.edges && e.count >= 1 && (e.from_slot < ext.slots || e.from_slot == UNEXPLORED)
    });
    (vertices_ok && slots_ok && edges_ok)
        .then_some(())
        .ok_or("a node's changes lie outside its map")
}

/// The history's degrees and measurements must be ones a step accepts.
pub(super) fn check_history(history: &History) -> Check {
    let ok = history
        .degrees
        .iter()
        .all(|&g| 1 <= g && i64::from(g) <= MAX_DEGREE)
        && history
            .z_v0
            .iter()
            .chain(&history.z_e)
            .chain(&history.z_v)
            .all(|x| x.is_finite());
    ok.then_some(())
        .ok_or("its history holds impossible measurements")
}

/// The leaves and dormant branches must be the tree's childless nodes, each once, every
/// other node must branch (a writer folds the rest, and the tracker folds only the nodes it
/// leaves with one child), and the leaves' log-posteriors must be logs of probabilities.
pub(super) fn check_tips(
    tree: &Tree,
    ids: &[NodeId],
    leaves: &[NodeId],
    log_post: &[f64],
    dormant: &[Dormant],
) -> Check {
    let childless = ids
        .iter()
        .filter(|&&id| tree.node(id).live_children() == 0)
        .count();
    if ids.iter().any(|&id| tree.node(id).live_children() == 1) {
        return Err("its tree has a node with one child, which a writer folds");
    }
    let mut seen = std::collections::HashSet::new();
    let ok = !leaves.is_empty()
        && childless == leaves.len() + dormant.len()
        && leaves
            .iter()
            .chain(dormant.iter().map(|d| &d.node))
            .all(|&l| tree.node(l).live_children() == 0 && seen.insert(l.index()))
        && log_post
            .iter()
            .all(|p| p.is_finite() || *p == f64::NEG_INFINITY);
    ok.then_some(())
        .ok_or("its leaves are not the tree's leaves")
}

impl Tracker {
    /// Materialise every leaf and dormant branch and check that it is a map: twins in
    /// range and mutual, the state on the map, statistics sane. A damaged change panics
    /// while it is applied (the tree's own checks), which is caught here.
    pub(super) fn check_maps(&self) -> Check {
        let k = self.k;
        let all = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let mut all = self.hypotheses(None);
            let mut cursor = Cursor::new(&self.tree);
            for d in &self.dormant {
                all.push(self.materialise(&mut cursor, d.node, d.score));
            }
            all
        }))
        .map_err(|_| "its hypotheses do not form maps")?;
        for h in &all {
            let slots = &h.map.slots;
            let twins_ok = slots.iter().enumerate().all(|(x, row)| {
                !row.is_empty()
                    && row.iter().enumerate().all(|(s, t)| match *t {
                        None => true,
                        Some((w, b)) => slots
                            .get(w as usize)
                            .and_then(|r| r.get(b as usize))
                            .is_some_and(|back| {
                                *back == Some((x as u32, s as u32))
                                    && (w, b) != (x as u32, s as u32)
                            }),
                    })
            });
            let explored: usize = slots.iter().flatten().filter(|t| t.is_some()).count();
            let state_ok = slots.get(h.vertex as usize).is_some_and(|row| {
                (h.arrival_edge as usize) < row.len()
                    && (k == 0 || row[h.arrival_edge as usize].is_some())
            });
            let stats_ok = h
                .map
                .vertex_counts
                .iter()
                .chain(&h.map.edge_counts)
                .all(|&c| c >= 1)
                && h.map
                    .vertex_means
                    .iter()
                    .chain(&h.map.edge_means)
                    .all(|m| m.is_finite())
                && h.last_visits.iter().flatten().all(|&j| j <= k)
                && h.junction_means
                    .iter()
                    .flatten()
                    .flatten()
                    .all(|m| m.is_finite())
                // Only the start waits, with an infinite variance, for its first revisit.
                && h.headings.iter().flatten().enumerate().all(|(x, &[m, p])| {
                    m.is_finite() && (p.is_finite() && p >= 0.0 || x == 0 && p == f64::INFINITY)
                })
                && !h.log_likelihood.is_nan()
                && h.log_likelihood < f64::INFINITY;
            if !(twins_ok && explored == 2 * h.map.edges.len() && state_ok && stats_ok) {
                return Err("its hypotheses do not form maps");
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::{Noise, Options, Tracker};

    /// A tree with a node of one child, which the tracker always folds, is refused; the
    /// same tree folded is accepted.
    #[test]
    fn a_node_with_one_child_is_refused() {
        use super::check_tips;
        use crate::map::Extent;
        use crate::tree::{Change, ChildSpec, Tree};
        let spec = |tree: &Tree| ChildSpec {
            parent: tree.root(),
            vertex: 1,
            arrival: 0,
            extent: Extent {
                vertices: 2,
                edges: 1,
                slots: 6,
            },
            log_lik: 0.0,
            log_arrival: 0.0,
            change: Change::NewVertex { slot: 0, degree: 3 },
        };
        let mut chain = Tree::new(3, &[0.0], 1);
        let leaf = chain.add_child(spec(&chain), &[1.0, 1.0]);
        let ids: Vec<_> = chain.ids().collect();
        assert!(check_tips(&chain, &ids, &[leaf], &[0.0], &[]).is_err());
        let mut folded = Tree::new(3, &[0.0], 1);
        let leaf = folded.replace_leaf(spec(&folded), &[1.0, 1.0]);
        let ids: Vec<_> = folded.ids().collect();
        assert_eq!(check_tips(&folded, &ids, &[leaf], &[0.0], &[]), Ok(()));
    }

    /// A version 4 checkpoint round-trips its odometry and junction angles, a version 5 one
    /// its heading too, and one whose odometry no robot could report (a distance counter
    /// going back) is refused.
    #[test]
    fn sensed_geometry_round_trips_and_is_checked() {
        for heading in [false, true] {
            sensed_geometry_round_trips(heading);
        }
    }

    fn sensed_geometry_round_trips(heading: bool) {
        use crate::Sensed;
        let noise = || Noise::isotropic("n", 1.0).unwrap();
        let options = Options {
            odometry_drift: Some((0.1, 0.02)),
            junction_sd: Some(0.1),
            heading,
            ..Options::new(noise(), noise())
        };
        let tau = std::f64::consts::TAU;
        let start = Sensed {
            odometry: Some([0.0; 3]),
            distance: None,
            junction_angles: Some(&[1.0, 2.0, tau - 3.0]),
        };
        let mut t = Tracker::with_start(3, &[0.0], &start, options).unwrap();
        let step = Sensed {
            odometry: Some([2.0, 0.0, 0.0]),
            distance: Some(2.0),
            junction_angles: Some(&[tau]),
        };
        t.step_sensed(0, 1, &[1.0], &[0.0], &step, &mut || false)
            .unwrap();
        let back = Tracker::from_bytes(&t.to_bytes(), 1).unwrap();
        assert_eq!(back.to_bytes(), t.to_bytes());
        assert_eq!(back.history.track, t.history.track);
        assert_eq!(back.options().heading, heading);
        assert_eq!(t.to_bytes()[8], if heading { 5 } else { 4 }, "the version");
        t.history.track.distances[1] = -1.0;
        let err = Tracker::from_bytes(&t.to_bytes(), 1)
            .err()
            .expect("refused");
        assert!(err.to_string().contains("distance: must increase"), "{err}");
    }

    /// A checkpoint whose checksum is right but whose last visit of a place is no time a
    /// step writes (negative, fractional, not finite, after the last step) is refused: a
    /// saturating cast must not turn it into a valid-looking one (found in review).
    #[test]
    fn a_last_visit_no_step_writes_is_refused() {
        use crate::checkpoint::seal_as;
        use crate::scoring::{NewPlace, Prior};
        use crate::Sensed;
        // Values chosen so that the new place's last visit, 1.0, is the payload's only 1.0.
        let noise = || Noise::isotropic("n", 0.9).unwrap();
        let options = Options {
            odometry_drift: Some((0.1, 0.02)),
            prior: Prior::Arrival {
                new_place: NewPlace::Learned { a: 2.0, b: 3.0 },
            },
            ..Options::new(noise(), noise())
        };
        let start = Sensed {
            odometry: Some([0.0; 3]),
            distance: None,
            junction_angles: None,
        };
        let mut t = Tracker::with_start(3, &[0.3], &start, options).unwrap();
        let step = Sensed {
            odometry: Some([2.5, 0.0, 0.0]),
            distance: Some(2.5),
            junction_angles: None,
        };
        t.step_sensed(0, 1, &[0.7], &[0.2], &step, &mut || false)
            .unwrap();
        let bytes = t.to_bytes();
        let (version, payload) = (4, bytes[24..bytes.len() - 8].to_vec());
        let one = 1.0f64.to_le_bytes();
        let at: Vec<usize> = (0..payload.len() - 7)
            .filter(|&i| payload[i..i + 8] == one)
            .collect();
        assert_eq!(at.len(), 1, "the last visit is the payload's only 1.0");
        assert!(Tracker::from_bytes(&seal_as(payload.clone(), version), 1).is_ok());
        for bad in [0.5, -1.0, f64::NAN, f64::INFINITY, 2.0] {
            let mut damaged = payload.clone();
            damaged[at[0]..at[0] + 8].copy_from_slice(&bad.to_le_bytes());
            let err = Tracker::from_bytes(&seal_as(damaged, version), 1)
                .err()
                .unwrap_or_else(|| panic!("last visit {bad} accepted"));
            assert!(err.to_string().contains("checkpoint"), "{err}");
        }
    }

    /// A checkpoint whose checksum is right but whose places have more corridors than a
    /// step accepts (`MAX_DEGREE`), in a merged delta (the root) or a fresh node's change,
    /// is refused, sizes made to agree; at `MAX_DEGREE` itself it loads.
    #[test]
    fn a_degree_no_step_accepts_is_refused() {
        use crate::checkpoint::seal_as;
        use crate::options::MAX_DEGREE;
        let words = |ws: &[u32]| ws.iter().flat_map(|w| w.to_le_bytes()).collect::<Vec<u8>>();
        let find = |payload: &[u8], ws: &[u32]| {
            let pat = words(ws);
            let at: Vec<usize> = (0..=payload.len() - pat.len())
                .filter(|&i| payload[i..i + pat.len()] == pat[..])
                .collect();
            assert_eq!(at.len(), 1, "{ws:?} is in the payload once");
            at[0]
        };
        let put = |payload: &mut [u8], at: usize, w: u32| {
            payload[at..at + 4].copy_from_slice(&w.to_le_bytes());
        };
        // The payload between the header (its version at 8..12) and the checksum.
        let open = |bytes: &[u8]| {
            let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
            (bytes[24..bytes.len() - 8].to_vec(), version)
        };
        let load = |(payload, version)| Tracker::from_bytes(&seal_as(payload, version), 1);
        let noise = || Noise::isotropic("n", 1.0).unwrap();
        let (top, over) = (MAX_DEGREE as u32, MAX_DEGREE as u32 + 1);
        // The root alone: parent none, vertex 0, arrival 0, sizes (1, 0, 7), and its delta's
        // vertex record (0, degree 7, offset 0, count 1).
        let t = Tracker::new(7, &[0.25], Options::new(noise(), noise())).unwrap();
        let (payload, version) = open(&t.to_bytes());
        let sizes = find(&payload, &[u32::MAX, 0, 0, 1, 0, 7]) + 20;
        let record = find(&payload, &[0, 7, 0, 1]) + 4;
        for (degree, ok) in [(top, true), (over, false)] {
            let mut damaged = payload.clone();
            put(&mut damaged, sizes, degree);
            put(&mut damaged, record, degree);
            let result = load((damaged, version));
            assert_eq!(result.is_ok(), ok, "root of degree {degree}");
        }
        // A fresh new place of degree 7 beside six loop closures: sizes (3, 2, 21), its
        // change (kind 1, slot, degree 7) after the two log values.
        let mut t = Tracker::new(7, &[0.25], Options::new(noise(), noise())).unwrap();
        t.step(0, 7, &[0.5], &[0.25]).unwrap();
        t.step(1, 7, &[0.5], &[0.25]).unwrap();
        assert!(
            t.leaves.len() > 1,
            "the new place has siblings, so it stays fresh"
        );
        let (payload, version) = open(&t.to_bytes());
        let sizes = find(&payload, &[3, 2, 21]) + 8;
        let degree_at = sizes + 4 + 16 + 1 + 4;
        assert_eq!(payload[sizes + 4 + 16], 1, "a new place's change");
        assert_eq!(payload[degree_at..degree_at + 4], 7u32.to_le_bytes());
        for (degree, ok) in [(top, true), (over, false)] {
            let mut damaged = payload.clone();
            put(&mut damaged, sizes, 14 + degree);
            put(&mut damaged, degree_at, degree);
            let result = load((damaged, version));
            assert_eq!(result.is_ok(), ok, "new place of degree {degree}");
        }
    }

    /// A checkpoint whose checksum is right but whose leaf records a larger map than its
    /// changes build (found in review: the next step indexed past the map) is refused.
    #[test]
    fn a_node_that_misstates_its_size_is_refused() {
        let noise = || Noise::isotropic("n", 1.0).unwrap();
        let mut t = Tracker::new(3, &[0.0], Options::new(noise(), noise())).unwrap();
        t.step(0, 3, &[0.0], &[0.0]).unwrap();
        assert!(Tracker::from_bytes(&t.to_bytes(), 1).is_ok());
        let leaf = t.leaves[0];
        t.tree.node_mut(leaf).extent.vertices += 1;
        let err = Tracker::from_bytes(&t.to_bytes(), 1)
            .err()
            .expect("refused");
        assert!(err.to_string().contains("checkpoint"), "{err}");
    }
}
