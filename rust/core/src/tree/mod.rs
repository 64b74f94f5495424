//! The hypothesis tree: an arena of nodes, each holding its parent's id, its state, its
//! log-likelihood and only what it changed in the map, as absolute values (`delta`). A
//! child shares everything else with its ancestors (a persistent structure); a leaf's full
//! map exists only while a [`Cursor`]'s working map is positioned at it (`cursor`).
//!
//! Between steps, [`Tree::fold_chains`] folds every node with a single live child into
//! that child: chains never build up, every internal node branches, and the live tree
//! holds fewer than two nodes per leaf.

mod cursor;
mod delta;

pub(crate) use cursor::{Cursor, View};
pub(crate) use delta::{Change, Delta, EdgeEntry, SlotEntry, VertexEntry};

use delta::entries_of;

use crate::arena::{Arena, Id};
use crate::map::{copy_short, Extent};

pub type NodeId = Id<Node>;

#[derive(Debug, Clone)]
pub struct Node {
    /// `None` for the root.
    parent: Option<NodeId>,
    /// Children alive in the tree (the next level's survivors and dormant branches).
    live_children: u32,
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

/// The tree: nodes and the pool of fresh nodes' new means.
#[derive(Clone)]
pub struct Tree {
    nodes: Arena<Node>,
    /// Fresh nodes' new means, `stride = d_e + d_v` values per node id: `[edge | vertex]`.
    means: Vec<f64>,
    d_e: usize,
    d_v: usize,
    root: NodeId,
    /// Entries of a fresh node while folding.
    scratch: Delta,
}

/// Memory the tree holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Memory {
    /// Nodes alive: the leaves, the dormant branches and their ancestors.
    pub nodes: usize,
    /// Bytes the live nodes and their deltas use.
    pub live_bytes: usize,
    /// Bytes allocated for them, including room kept for reuse (freed node slots, the
    /// growth margin of vectors); what the process holds.
    pub allocated_bytes: usize,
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
        let delta = Delta {
            vertices: vec![VertexEntry {
                x: 0,
                degree,
                offset: 0,
                count: 1,
            }],
            vertex_means: z_v0.to_vec(),
            ..Delta::default()
        };
        let extent = Extent {
            vertices: 1,
            edges: 0,
            slots: degree,
        };
        let mut tree = Tree::empty(d_e, d_v);
        let root = Node::new(
            None,
            0,
            0,
            extent,
            (0.0, 0.0),
            Change::Merged(Box::new(delta)),
        );
        tree.insert(root, None);
        tree
    }

    /// A tree without nodes, for [`Tree::insert`] to fill; the first node is the root.
    pub(crate) fn empty(d_e: usize, d_v: usize) -> Self {
        Tree {
            nodes: Arena::default(),
            means: Vec::new(),
            d_e,
            d_v,
            root: Id::new(0),
            scratch: Delta::default(),
        }
    }

    /// Add a node whose parent (if any) is in the tree, with a fresh node's new means
    /// `[edge | vertex]`; a node without parent becomes the root.
    pub(crate) fn insert(&mut self, node: Node, fresh_means: Option<&[f64]>) -> NodeId {
        let parent = node.parent;
        let id = self.nodes.alloc(node);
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
        let stride = self.stride();
        &self.means[id.index() * stride..(id.index() + 1) * stride]
    }

    fn stride(&self) -> usize {
        self.d_e + self.d_v
    }

    pub(crate) fn d_e(&self) -> usize {
        self.d_e
    }

    /// What the tree holds. Walking all nodes is a query, not part of a step.
    pub fn memory(&self) -> Memory {
        use std::mem::size_of;
        let per_node = size_of::<Option<Node>>() + self.stride() * 8;
        let mut m = Memory {
            nodes: self.nodes.len(),
            live_bytes: self.nodes.len() * per_node,
            allocated_bytes: self.nodes.table_bytes() + self.means.capacity() * 8,
        };
        for n in self.nodes.iter() {
            if let Change::Merged(d) = &n.change {
                m.live_bytes += size_of::<Delta>() + d.live_bytes();
                m.allocated_bytes += size_of::<Delta>() + d.heap_bytes();
            }
        }
        m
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

    /// Release a node that has no live children. With `cascade`, also release every
    /// ancestor left without children, so dead branches go at once.
    pub(crate) fn release(&mut self, id: NodeId, cascade: bool) {
        let mut id = id;
        loop {
            let node = self.nodes.free(id);
            debug_assert_eq!(node.live_children, 0);
            let Some(p) = node.parent else { return };
            let parent = &mut self.nodes[p];
            parent.live_children -= 1;
            if !cascade || parent.live_children > 0 {
                return;
            }
            id = p;
        }
    }

    /// Fold every ancestor of `tips` that has a single live child into that child, so that
    /// every internal node branches. Visits each live node once; needs no map, since every
    /// change is absolute.
    pub(crate) fn fold_chains(&mut self, tips: impl IntoIterator<Item = NodeId>) {
        let mut seen = vec![false; self.nodes.capacity()];
        for tip in tips {
            let mut n = tip;
            while let Some(p) = self.nodes[n].parent {
                if self.nodes[p].live_children == 1 {
                    self.fold(p, n);
                    continue;
                }
                if std::mem::replace(&mut seen[p.index()], true) {
                    break;
                }
                n = p;
            }
        }
    }

    /// A fresh node's changes as absolute entries in `out`.
    fn fresh_entries(&self, id: NodeId, out: &mut Delta) {
        let (em, vm) = self.fresh_means(id).split_at(self.d_e);
        out.clear();
        entries_of(&self.nodes[id], em, vm, out);
    }

    /// Fold `parent`, which has `child` as its only live child, into `child`: the child
    /// takes the parent's place with the changes of both.
    fn fold(&mut self, parent: NodeId, child: NodeId) {
        let (d_e, d_v) = (self.d_e, self.d_v);
        let mut scratch = std::mem::take(&mut self.scratch);
        let mut delta = match std::mem::replace(
            &mut self.nodes[parent].change,
            Change::Merged(Box::default()),
        ) {
            Change::Merged(d) => d,
            fresh => {
                // Put the change back for a moment: the entries are read from the node.
                self.nodes[parent].change = fresh;
                self.fresh_entries(parent, &mut scratch);
                Box::new(std::mem::take(&mut scratch))
            }
        };
        match &self.nodes[child].change {
            Change::Merged(later) => delta.absorb(later, d_e, d_v),
            _ => {
                self.fresh_entries(child, &mut scratch);
                delta.absorb(&scratch, d_e, d_v);
            }
        }
        self.scratch = scratch;
        let grandparent = self.nodes[parent].parent;
        {
            let c = &mut self.nodes[child];
            c.change = Change::Merged(delta);
            c.parent = grandparent;
        }
        self.nodes[parent].live_children = 0;
        self.nodes.free(parent);
        if self.root == parent {
            self.root = child;
        }
    }
}
