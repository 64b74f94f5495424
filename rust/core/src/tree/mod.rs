//! The hypothesis tree: an arena of nodes, each holding its parent's id, its state, its
//! log-likelihood and only what it changed in the map, as absolute values (`delta`). A
//! child shares everything else with its ancestors (a persistent structure); a leaf's full
//! map exists only while a [`Cursor`]'s working map is positioned at it (`cursor`).
//!
//! A leaf with one child becomes that child in place ([`Tree::replace_leaf`]), and between
//! steps [`Tree::fold_singles`] folds every other node left with a single live child into
//! that child: chains never build up, every internal node branches, and the live tree
//! holds fewer than two nodes per leaf.

mod cursor;
mod delta;

pub(crate) use cursor::{Cursor, View};
pub(crate) use delta::{Change, Delta, DeltaRef, EdgeEntry, SlotEntry, VertexEntry};

use delta::{Entries, Fresh, Pool, Pooled};

use crate::arena::{Arena, Id};
use crate::map::{copy_short, Extent};

pub type NodeId = Id<Node>;

#[derive(Debug, Clone)]
pub struct Node {
    /// `None` for the root.
    parent: Option<NodeId>,
    /// Children alive in the tree (the next level's survivors and dormant branches).
    live_children: u32,
    /// Larger than every ancestor's: the order nodes were inserted in, renumbered before
    /// it overflows. A cursor tells by it which of its frames can be a node's ancestors.
    label: u32,
    /// State `(v, alpha)`.
    pub vertex: u32,
    pub arrival: u32,
    /// Sizes of this node's map.
    pub extent: Extent,
    pub log_lik: f64,
    /// The sum of the logs of the map's arrival decisions (docs/model.md 8.7; 0 unless the
    /// arrival prior is on).
    pub log_arrival: f64,
    change: Change,
}

impl Node {
    /// A node without live children yet.
    pub(crate) fn new(
        parent: Option<NodeId>,
        vertex: u32,
        arrival: u32,
        extent: Extent,
        (log_lik, log_arrival): (f64, f64),
        change: Change,
    ) -> Self {
        Node {
            parent,
            live_children: 0,
            label: 0,
            vertex,
            arrival,
            extent,
            log_lik,
            log_arrival,
            change,
        }
    }

    pub fn live_children(&self) -> u32 {
        self.live_children
    }

    pub(crate) fn parent(&self) -> Option<NodeId> {
        self.parent
    }

    pub(crate) fn change(&self) -> &Change {
        &self.change
    }
}

/// The tree: nodes, the pool of fresh nodes' new means and the pool of merged nodes'
/// deltas.
#[derive(Clone)]
pub struct Tree {
    nodes: Arena<Node>,
    /// Fresh nodes' new means, `stride = d_e + d_v` values per node id: `[edge | vertex]`.
    means: Vec<f64>,
    deltas: Pool,
    d_e: usize,
    d_v: usize,
    root: NodeId,
    /// The next node's label.
    next_label: u32,
    /// The delta a fold builds.
    scratch: Delta,
    /// Nodes left with one live child since the last [`Tree::fold_singles`] (some may have
    /// lost it or gained another since).
    singles: Vec<NodeId>,
}

/// Memory the tracker holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Memory {
    /// Nodes alive: the leaves, the dormant branches and their ancestors.
    pub nodes: usize,
    /// Bytes the live nodes and their deltas use.
    pub live_bytes: usize,
    /// Bytes allocated for the tree, including room kept for reuse (freed node slots, the
    /// holes of the delta pool, the growth margin of vectors).
    pub allocated_bytes: usize,
    /// Bytes the tracker holds in all: `allocated_bytes`, and the buffers kept from step to
    /// step (the expansion's children, working maps and undo logs), the leaves, the
    /// dormant set and the measurement history.
    pub held_bytes: usize,
}

/// A child the expansion decided on, not yet in the tree; its means are the caller's.
#[derive(Debug, Clone)]
pub(crate) struct ChildSpec {
    pub parent: NodeId,
    pub vertex: u32,
    pub arrival: u32,
    pub extent: Extent,
    pub log_lik: f64,
    pub log_arrival: f64,
    pub change: Change,
}

impl Tree {
    /// A tree holding only the root: one vertex of `degree` unexplored slots, measured `z_v0`.
    pub fn new(degree: u32, z_v0: &[f64], d_e: usize) -> Self {
        let d_v = z_v0.len();
        let mut delta = Delta::default();
        delta.push_vertex(VertexEntry {
            x: 0,
            degree,
            offset: 0,
            count: 1,
        });
        delta.set_means(z_v0.to_vec(), Vec::new());
        let extent = Extent {
            vertices: 1,
            edges: 0,
            slots: degree,
        };
        let mut tree = Tree::empty(d_e, d_v);
        let change = tree.pool(&delta);
        let root = Node::new(None, 0, 0, extent, (0.0, 0.0), change);
        tree.insert(root, None);
        tree
    }

    /// A tree without nodes, for [`Tree::insert`] to fill; the first node is the root.
    pub(crate) fn empty(d_e: usize, d_v: usize) -> Self {
        Tree {
            nodes: Arena::default(),
            means: Vec::new(),
            deltas: Pool::default(),
            d_e,
            d_v,
            root: Id::new(0),
            next_label: 0,
            scratch: Delta::default(),
            singles: Vec::new(),
        }
    }

    /// A merged change holding `delta`, for a node to [`Tree::insert`] (which records the
    /// node as its owner).
    pub(crate) fn pool(&mut self, delta: &Delta) -> Change {
        Change::Merged(self.deltas.store(&delta.as_ref(), None))
    }

    /// A merged node's delta.
    pub(crate) fn delta(&self, id: NodeId) -> DeltaRef<'_> {
        match self.nodes[id].change {
            Change::Merged(p) => self.deltas.get(p, self.d_e, self.d_v),
            _ => panic!("a fresh node has no delta"),
        }
    }

    /// A node's entries, read in place.
    #[inline(always)]
    pub(crate) fn entries(&self, id: NodeId) -> Entries<'_> {
        let node = &self.nodes[id];
        match node.change {
            Change::Merged(p) => Entries::Pooled(self.deltas.get(p, self.d_e, self.d_v)),
            _ => Entries::Fresh(fresh_change(
                &self.nodes,
                &self.means,
                (self.stride(), self.d_e),
                id,
            )),
        }
    }

    /// Add a node whose parent (if any) is in the tree, with a fresh node's new means
    /// `[edge | vertex]`; a node without parent becomes the root.
    pub(crate) fn insert(&mut self, mut node: Node, fresh_means: Option<&[f64]>) -> NodeId {
        if self.next_label == u32::MAX {
            self.relabel();
        }
        node.label = self.next_label;
        self.next_label += 1;
        let parent = node.parent;
        let merged = match node.change {
            Change::Merged(p) => Some(p),
            _ => None,
        };
        let id = self.nodes.alloc(node);
        if let Some(p) = merged {
            self.deltas.set_owner(p, id.index());
        }
        match parent {
            Some(p) => self.nodes[p].live_children += 1,
            None => self.root = id,
        }
        if let Some(means) = fresh_means {
            let stride = self.stride();
            let end = (id.index() + 1) * stride;
            if self.means.len() < end {
                self.means.resize(end, 0.0);
            }
            copy_short(&mut self.means[id.index() * stride..end], means);
        }
        id
    }

    /// The edge dimension; fixed by the first step when the edge noise did not fix it.
    pub(crate) fn set_edge_dim(&mut self, d_e: usize) {
        debug_assert_eq!(self.nodes.len(), 1, "only the root may exist");
        self.d_e = d_e;
    }

    pub fn root(&self) -> NodeId {
        self.root
    }

    pub fn node(&self, id: NodeId) -> &Node {
        &self.nodes[id]
    }

    #[cfg(test)]
    pub(crate) fn node_mut(&mut self, id: NodeId) -> &mut Node {
        &mut self.nodes[id]
    }

    pub fn num_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// The live nodes' ids, in arena order.
    pub(crate) fn ids(&self) -> impl Iterator<Item = NodeId> + '_ {
        self.nodes.ids()
    }

    /// A fresh node's new means `[edge | vertex]`.
    pub(crate) fn fresh_means(&self, id: NodeId) -> &[f64] {
        node_means(&self.means, self.stride(), id)
    }

    fn stride(&self) -> usize {
        self.d_e + self.d_v
    }

    pub(crate) fn d_e(&self) -> usize {
        self.d_e
    }

    pub(crate) fn d_v(&self) -> usize {
        self.d_v
    }

    /// What the tree holds (`held_bytes` the tree's own).
    pub fn memory(&self) -> Memory {
        use std::mem::size_of;
        let per_node = size_of::<Option<Node>>() + self.stride() * 8;
        let allocated_bytes = self.nodes.table_bytes()
            + self.means.capacity() * 8
            + self.deltas.allocated_bytes()
            + self.scratch.heap_bytes()
            + crate::arena::heap_bytes(&self.singles);
        Memory {
            nodes: self.nodes.len(),
            live_bytes: self.nodes.len() * per_node + self.deltas.live_bytes(),
            allocated_bytes,
            held_bytes: allocated_bytes,
        }
    }

    /// Give back the spare room of the tree's tables and pools, after a step.
    pub(crate) fn shrink(&mut self) {
        self.nodes.shrink();
        self.means.truncate(self.nodes.table_len() * self.stride());
        crate::arena::shrink_slack(&mut self.means);
        self.deltas.shrink();
    }

    /// Add a child (a fresh node) with its new means `[edge | vertex]`.
    pub(crate) fn add_child(&mut self, spec: ChildSpec, means: &[f64]) -> NodeId {
        let node = Node::new(
            Some(spec.parent),
            spec.vertex,
            spec.arrival,
            spec.extent,
            (spec.log_lik, spec.log_arrival),
            spec.change,
        );
        self.insert(node, Some(means))
    }

    /// Write `spec`, the only child of the leaf `spec.parent`, over that leaf, with its new
    /// means `[edge | vertex]`: the node [`Tree::fold`] leaves of the leaf and a child
    /// added by [`Tree::add_child`], in the leaf's place and without a place of its own.
    /// Returns the leaf's id, now the child's.
    pub(crate) fn replace_leaf(&mut self, spec: ChildSpec, means: &[f64]) -> NodeId {
        let id = spec.parent;
        debug_assert_eq!(self.nodes[id].live_children, 0, "a leaf has no children");
        if self.next_label == u32::MAX {
            self.relabel();
        }
        let mut node = Node::new(
            self.nodes[id].parent,
            spec.vertex,
            spec.arrival,
            spec.extent,
            (spec.log_lik, spec.log_arrival),
            spec.change,
        );
        let (em, vm) = means.split_at(self.d_e);
        let later = Fresh::new(&node, em, vm);
        let dims = (self.stride(), self.d_e, self.d_v);
        let merged = fold_onto(
            &mut self.deltas,
            &self.nodes,
            &self.means,
            dims,
            (id, &later),
            id,
        );
        node.change = Change::Merged(merged);
        node.label = self.next_label;
        self.next_label += 1;
        self.nodes[id] = node;
        id
    }

    /// Release a node that has no live children. With `cascade`, also release every
    /// ancestor left without children, so dead branches go at once.
    pub(crate) fn release(&mut self, id: NodeId, cascade: bool) {
        let mut id = id;
        loop {
            let node = self.nodes.free(id);
            debug_assert_eq!(node.live_children, 0);
            if let Change::Merged(p) = node.change {
                self.deltas.release(p, self.d_e, self.d_v);
            }
            let Some(p) = node.parent else { return };
            let parent = &mut self.nodes[p];
            parent.live_children -= 1;
            if parent.live_children == 1 {
                self.singles.push(p);
            }
            if !cascade || parent.live_children > 0 {
                return;
            }
            id = p;
        }
    }

    /// A leaf of the last step without surviving children: released (with the ancestors it
    /// leaves childless) unless dormant branches hang from it, and left to
    /// [`Tree::fold_singles`] when one does.
    pub(crate) fn retire_leaf(&mut self, id: NodeId) {
        match self.nodes[id].live_children {
            0 => self.release(id, true),
            1 => self.singles.push(id),
            _ => {}
        }
    }

    /// Number the live nodes' labels from 0 in their order, so labels go on growing.
    fn relabel(&mut self) {
        let mut order: Vec<(u32, NodeId)> = self
            .nodes
            .ids()
            .map(|id| (self.nodes[id].label, id))
            .collect();
        order.sort_unstable_by_key(|&(label, _)| label);
        for (i, &(_, id)) in order.iter().enumerate() {
            self.nodes[id].label = i as u32;
        }
        self.next_label = order.len() as u32;
    }

    /// Fold every node left with a single live child ([`Tree::release`],
    /// [`Tree::retire_leaf`]) into that child, each chain of them from its lowest, so that
    /// every internal node branches. The children are found in one pass over the arena in
    /// index order, which reads the table forwards, rather than by walking up from every
    /// leaf; needs no map, since every change is absolute.
    pub(crate) fn fold_singles(&mut self) {
        let bit = |id: NodeId| (id.index() / 64, 1u64 << (id.index() % 64));
        let mut marked = vec![0u64; self.nodes.table_len().div_ceil(64)];
        let is_marked = |marked: &[u64], id: NodeId| {
            let (w, b) = bit(id);
            marked[w] & b != 0
        };
        let mut any = false;
        for &id in &self.singles {
            if self.nodes.get(id).is_some_and(|n| n.live_children == 1) {
                let (w, b) = bit(id);
                marked[w] |= b;
                any = true;
            }
        }
        self.singles.clear();
        if any {
            let lowest: Vec<NodeId> = self
                .nodes
                .ids()
                .filter(|&id| {
                    let parent = self.nodes[id].parent;
                    parent.is_some_and(|p| is_marked(&marked, p)) && !is_marked(&marked, id)
                })
                .collect();
            for child in lowest {
                while let Some(p) = self.nodes[child].parent.filter(|&p| is_marked(&marked, p)) {
                    self.fold(p, child);
                }
            }
        }
        self.compact();
    }

    /// Fold `parent`, which has `child` as its only live child, into `child`: the child
    /// takes the parent's place with the changes of both.
    fn fold(&mut self, parent: NodeId, child: NodeId) {
        let dims = (self.stride(), self.d_e, self.d_v);
        // The common fold, a node's one fresh child: straight into the pool.
        let merged = match self.nodes[child].change {
            Change::Merged(_) => self.fold_through_scratch(parent, child),
            _ => {
                let (nodes, means) = (&self.nodes, &self.means);
                let later = fresh_change(nodes, means, (dims.0, dims.1), child);
                fold_onto(
                    &mut self.deltas,
                    nodes,
                    means,
                    dims,
                    (parent, &later),
                    child,
                )
            }
        };
        let merged = Change::Merged(merged);
        let grandparent = self.nodes[parent].parent;
        {
            let c = &mut self.nodes[child];
            c.change = merged;
            c.parent = grandparent;
        }
        self.nodes[parent].live_children = 0;
        self.nodes.free(parent);
        if self.root == parent {
            self.root = child;
        }
    }

    /// Fold `parent`'s and `child`'s entries in the scratch delta and pool the result,
    /// releasing theirs: for a merged child (a fresh one goes straight to the pool).
    fn fold_through_scratch(&mut self, parent: NodeId, child: NodeId) -> Pooled {
        let (d_e, d_v) = (self.d_e, self.d_v);
        let mut scratch = std::mem::take(&mut self.scratch);
        scratch.clear();
        match self.entries(parent) {
            Entries::Pooled(d) => scratch.copy_from(&d),
            fresh => fresh.fold_into(&mut scratch, d_e, d_v),
        }
        self.entries(child).fold_into(&mut scratch, d_e, d_v);
        for id in [parent, child] {
            if let Change::Merged(p) = self.nodes[id].change {
                self.deltas.release(p, d_e, d_v);
            }
        }
        let merged = self.deltas.store(&scratch.as_ref(), Some(child.index()));
        self.scratch = scratch;
        merged
    }

    /// Compact the pool of deltas once it holds many holes.
    fn compact(&mut self) {
        let nodes = &mut self.nodes;
        self.deltas.compact(self.d_e, self.d_v, |owner, at| {
            nodes[Id::new(owner)].change = Change::Merged(at);
        });
    }
}

/// Node `id`'s row `[edge | vertex]` of the tree's fresh means, `stride` wide.
fn node_means(means: &[f64], stride: usize, id: NodeId) -> &[f64] {
    &means[id.index() * stride..(id.index() + 1) * stride]
}

/// The fresh change `later` written on top of node `under`'s change, pooled for node `owner`:
/// straight into the pool, in place of `under`'s delta when it has one. `dims` are
/// `(stride, d_e, d_v)`.
fn fold_onto(
    deltas: &mut Pool,
    nodes: &Arena<Node>,
    means: &[f64],
    (stride, d_e, d_v): (usize, usize, usize),
    (under, later): (NodeId, &Fresh<'_>),
    owner: NodeId,
) -> Pooled {
    match nodes[under].change {
        Change::Merged(p) => deltas.fold_fresh(p, later, (d_e, d_v), owner.index()),
        _ => {
            let first = fresh_change(nodes, means, (stride, d_e), under);
            deltas.store_fresh_pair(&first, later, owner.index())
        }
    }
}

/// Fresh node `id`'s change, from its fields and its row of the fresh means (`d_e` edge
/// values first): on the fields alone, so a caller may write the pool meanwhile.
#[inline(always)]
fn fresh_change<'a>(
    nodes: &'a Arena<Node>,
    means: &'a [f64],
    (stride, d_e): (usize, usize),
    id: NodeId,
) -> Fresh<'a> {
    let (em, vm) = node_means(means, stride, id).split_at(d_e);
    Fresh::new(&nodes[id], em, vm)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A child of `parent` by `change` (a new vertex has degree 3).
    fn spec(tree: &Tree, parent: NodeId, change: Change) -> ChildSpec {
        let ext = tree.node(parent).extent;
        let extent = match change {
            Change::NewVertex { degree, .. } => Extent {
                vertices: ext.vertices + 1,
                edges: ext.edges + 1,
                slots: ext.slots + degree,
            },
            _ => Extent {
                edges: ext.edges + 1,
                ..ext
            },
        };
        ChildSpec {
            parent,
            vertex: extent.vertices - 1,
            arrival: 0,
            extent,
            log_lik: -1.5,
            log_arrival: 0.0,
            change,
        }
    }

    /// The map of `leaf`, written out.
    fn snapshot(tree: &Tree, leaf: NodeId) -> crate::map::Snapshot {
        let mut cursor = Cursor::new(tree);
        cursor.goto_parent(tree, leaf);
        cursor.apply_leaf(tree, leaf);
        cursor.map().snapshot()
    }

    fn new_vertex(slot: u32) -> Change {
        Change::NewVertex { slot, degree: 3 }
    }

    /// A child of `parent` by a new vertex through `slot`.
    fn child(tree: &mut Tree, parent: NodeId, slot: u32) -> NodeId {
        let s = spec(tree, parent, new_vertex(slot));
        tree.add_child(s, &[1.0, f64::from(slot)])
    }

    /// A leaf's one child written over it leaves what the child added as a node of its own
    /// and folded into the leaf leaves: the same node, delta and map, in one node fewer of
    /// the arena, whether the leaf's change is merged (the root) or fresh.
    #[test]
    fn a_child_written_over_its_leaf_is_the_fold_of_the_two() {
        let root_only = Tree::new(3, &[0.5], 1);
        let root = root_only.root();
        let mut branching = root_only.clone();
        let a = child(&mut branching, root, 0);
        // A sibling, so that `a` stays fresh.
        child(&mut branching, root, 1);
        let closure = Change::Closure {
            slot: 2,
            twin: 5,
            vertex_count: 2,
        };
        let cases = [
            (root_only, root, new_vertex(1)),
            (branching.clone(), a, new_vertex(4)),
            (branching, a, closure),
        ];
        for (tree, leaf, change) in cases {
            let means = [3.0, -4.0];
            let child = spec(&tree, leaf, change);
            let mut folded = tree.clone();
            let c = folded.add_child(child.clone(), &means);
            folded.fold(leaf, c);
            let mut written = tree;
            let w = written.replace_leaf(child, &means);
            assert_eq!(w, leaf);
            let (x, y) = (folded.node(c), written.node(w));
            assert_eq!(
                (
                    x.parent,
                    x.live_children,
                    x.label,
                    x.vertex,
                    x.extent,
                    x.log_lik
                ),
                (
                    y.parent,
                    y.live_children,
                    y.label,
                    y.vertex,
                    y.extent,
                    y.log_lik
                )
            );
            let records = |d: DeltaRef<'_>| {
                format!(
                    "{:?} {:?} {:?} {:?} {:?}",
                    d.vertices().collect::<Vec<_>>(),
                    d.slots().collect::<Vec<_>>(),
                    d.edges().collect::<Vec<_>>(),
                    d.vertex_means(),
                    d.edge_means()
                )
            };
            assert_eq!(records(folded.delta(c)), records(written.delta(w)));
            assert_eq!(folded.num_nodes(), written.num_nodes());
            assert_eq!(folded.memory().live_bytes, written.memory().live_bytes);
            assert_eq!(snapshot(&folded, c), snapshot(&written, w));
        }
    }

    /// Before the first step fixes the edge dimension (0) the root's map is written all the
    /// same: a delta without edges needs no edge means.
    #[test]
    fn the_root_is_written_before_the_edge_dimension_is_known() {
        let tree = Tree::new(3, &[0.5], 0);
        let map = snapshot(&tree, tree.root());
        assert_eq!(map, {
            let mut m = crate::map::Map::new(0, 1);
            m.push_vertex(0, 3);
            m.set_vertex_stats(0, 1, &[0.5]);
            m.snapshot()
        });
    }

    /// Releasing leaves leaves a chain of single-child nodes above a branching one; folding
    /// the singles makes that node the root with the leaves' maps unchanged.
    #[test]
    fn singles_fold_into_their_lowest_branching_descendant() {
        let mut tree = Tree::new(3, &[0.5], 1);
        let root = tree.root();
        let a = child(&mut tree, root, 0);
        let b = child(&mut tree, root, 1);
        let a1 = child(&mut tree, a, 4);
        let a2 = child(&mut tree, a, 5);
        let x = child(&mut tree, a1, 1);
        let y = child(&mut tree, a1, 7);
        let b1 = child(&mut tree, b, 4);
        let b2 = child(&mut tree, b, 2);
        let before = [x, y].map(|leaf| snapshot(&tree, leaf));
        for leaf in [a2, b1, b2] {
            tree.retire_leaf(leaf);
        }
        // `a` and then the root were left with one child each; `b` went with its leaves.
        assert_eq!(tree.num_nodes(), 5);
        tree.fold_singles();
        assert_eq!(tree.num_nodes(), 3);
        assert_eq!(tree.root(), a1);
        assert_eq!(tree.node(a1).parent(), None);
        assert_eq!(tree.node(a1).live_children(), 2);
        assert_eq!([x, y].map(|leaf| snapshot(&tree, leaf)), before);
        assert_eq!(tree.node(x).parent(), Some(a1));
    }

    /// A leaf retired with one dormant branch is folded into it; one with two children, or
    /// with one child that gained a sibling since, stays.
    #[test]
    fn a_leaf_retired_with_one_branch_folds_into_it() {
        let mut tree = Tree::new(3, &[0.5], 1);
        let root = tree.root();
        let a = child(&mut tree, root, 0);
        let b = child(&mut tree, root, 1);
        let dormant = child(&mut tree, a, 4);
        let b1 = child(&mut tree, b, 4);
        let b2 = child(&mut tree, b, 5);
        let maps = [dormant, b1, b2].map(|leaf| snapshot(&tree, leaf));
        tree.retire_leaf(a);
        tree.retire_leaf(b);
        tree.fold_singles();
        assert_eq!(tree.num_nodes(), 5, "a went into its branch; b branches");
        assert_eq!(tree.node(dormant).parent(), Some(root));
        assert_eq!(tree.node(b).live_children(), 2);
        assert_eq!([dormant, b1, b2].map(|leaf| snapshot(&tree, leaf)), maps);
        // Recorded with one child, then given a second: not folded.
        let c = child(&mut tree, b1, 7);
        tree.retire_leaf(b1);
        child(&mut tree, b1, 8);
        tree.fold_singles();
        assert_eq!(tree.node(c).parent(), Some(b1));
        assert_eq!(tree.node(b1).live_children(), 2);
    }

    /// Labels that would overflow are renumbered, still growing down every path.
    #[test]
    fn labels_are_renumbered_before_they_overflow() {
        let mut tree = Tree::new(3, &[0.0], 1);
        let root = tree.root();
        let child = |tree: &mut Tree, parent: NodeId, slot: u32| {
            let ext = tree.node(parent).extent;
            let extent = Extent {
                vertices: ext.vertices + 1,
                edges: ext.edges + 1,
                slots: ext.slots + 3,
            };
            let change = Change::NewVertex { slot, degree: 3 };
            let node = Node::new(Some(parent), ext.vertices, 0, extent, (0.0, 0.0), change);
            tree.insert(node, Some(&[1.0, 1.0]))
        };
        let a = child(&mut tree, root, 0);
        let b = child(&mut tree, root, 1);
        tree.next_label = u32::MAX - 1;
        let c = child(&mut tree, a, 3);
        assert_eq!(tree.node(c).label, u32::MAX - 1);
        let d = child(&mut tree, c, 6);
        let labels: Vec<u32> = [root, a, b, c, d].map(|n| tree.node(n).label).into();
        assert_eq!(labels, [0, 1, 2, 3, 4]);
        assert_eq!(tree.next_label, 5);
        let mut cursor = Cursor::new(&tree);
        for leaf in [d, b] {
            cursor.goto_parent(&tree, leaf);
            cursor.apply_leaf(&tree, leaf);
            assert_eq!(cursor.map().extent(), tree.node(leaf).extent);
        }
    }
}
