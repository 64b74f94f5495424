//! The hypothesis tree: an arena of nodes, each holding its parent's id, its state, its
//! log-likelihood and only what it changed in the map, as absolute values. A child shares
//! everything else with its ancestors (a persistent structure); a leaf's full map exists
//! only while a [`Cursor`]'s working [`Map`] is positioned at it.
//!
//! A cursor walks the tree in leaf order (depth-first order, MODEL.md section 6), applying
//! the changes of ancestors on the way down and undoing them on the way up, so one pass
//! over all leaves costs the size of the live tree. A leaf itself is not applied: its
//! changes are an overlay that lookups consult first ([`View`]), and only a leaf whose
//! expansion needs its whole map (an unexplored departure) is written in. Cursors only
//! read the tree, so several walk it at once, one per thread. Between steps,
//! [`Tree::fold_chains`] folds every node with a single live child into that child: chains
//! never build up, every internal node branches, and the live tree holds fewer than two
//! nodes per leaf.

use std::collections::HashMap;

use crate::arena::{Arena, Id};
use crate::map::{copy_short, Extent, Map, Mark, UNEXPLORED};

pub type NodeId = Id<Node>;

/// What a node changed relative to its parent, as absolute values: applying it needs no
/// look at the parent's map.
#[derive(Debug, Clone)]
pub(crate) enum Change {
    /// Moved along the explored edge `edge`: its count and the arrival vertex's are now
    /// these (the new means are in the tree's pool).
    Move {
        edge: u32,
        edge_count: u32,
        vertex_count: u32,
    },
    /// Departed by the unexplored global `slot` to a new vertex of `degree` slots.
    NewVertex { slot: u32, degree: u32 },
    /// Closed a loop: twinned the unexplored global slots `slot` and `twin`; the arrival
    /// vertex's count is now `vertex_count`.
    Closure {
        slot: u32,
        twin: u32,
        vertex_count: u32,
    },
    /// Everything this node changed, after folding chains.
    Merged(Box<Delta>),
}

/// Absolute values written by a node: set semantics, one entry per key. Vertices it
/// creates come in increasing id order (the order they were discovered). An entry for an
/// element that exists below the node carries only statistics: a vertex's `degree` is 0
/// and an edge's `from_slot` is `UNEXPLORED`, since those never change once created.
#[derive(Debug, Default, Clone)]
///
/// The entries are crate-visible for the checkpoint codec, which writes and reads them.
pub(crate) struct Delta {
    pub(crate) vertices: Vec<VertexEntry>,
    /// `d_v` values per vertex entry.
    pub(crate) vertex_means: Vec<f64>,
    pub(crate) slots: Vec<SlotEntry>,
    pub(crate) edges: Vec<EdgeEntry>,
    /// `d_e` values per edge entry.
    pub(crate) edge_means: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct VertexEntry {
    pub(crate) x: u32,
    /// 0 when the entry only updates the statistics of an existing vertex.
    pub(crate) degree: u32,
    pub(crate) offset: u32,
    pub(crate) count: u32,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct SlotEntry {
    pub(crate) s: u32,
    pub(crate) twin: u32,
    pub(crate) edge: u32,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct EdgeEntry {
    pub(crate) e: u32,
    pub(crate) count: u32,
    /// `UNEXPLORED` when the entry only updates the statistics of an existing edge.
    pub(crate) from_slot: u32,
}

/// Folding a delta with more entries than this into another indexes the target first.
const SCAN_LIMIT: usize = 16;

impl Delta {
    fn clear(&mut self) {
        self.vertices.clear();
        self.vertex_means.clear();
        self.slots.clear();
        self.edges.clear();
        self.edge_means.clear();
    }

    fn len(&self) -> usize {
        self.vertices.len() + self.slots.len() + self.edges.len()
    }

    fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.vertices.capacity() * size_of::<VertexEntry>()
            + self.slots.capacity() * size_of::<SlotEntry>()
            + self.edges.capacity() * size_of::<EdgeEntry>()
            + (self.vertex_means.capacity() + self.edge_means.capacity()) * 8
    }

    fn live_bytes(&self) -> usize {
        use std::mem::size_of;
        self.vertices.len() * size_of::<VertexEntry>()
            + self.slots.len() * size_of::<SlotEntry>()
            + self.edges.len() * size_of::<EdgeEntry>()
            + (self.vertex_means.len() + self.edge_means.len()) * 8
    }

    #[inline]
    fn find_vertex(&self, x: u32) -> Option<usize> {
        self.vertices.iter().position(|v| v.x == x)
    }

    #[inline]
    fn find_edge(&self, e: u32) -> Option<usize> {
        self.edges.iter().position(|v| v.e == e)
    }

    #[inline]
    fn find_slot(&self, s: u32) -> Option<&SlotEntry> {
        self.slots.iter().find(|v| v.s == s)
    }

    /// Write a vertex entry at index `at` (an existing entry for the key, whose structure a
    /// statistics-only entry keeps) or append it.
    fn put_vertex(&mut self, at: Option<usize>, v: VertexEntry, mean: &[f64]) {
        let d = mean.len();
        match at {
            Some(i) => {
                let old = self.vertices[i];
                self.vertices[i] = if v.degree == 0 {
                    VertexEntry {
                        count: v.count,
                        ..old
                    }
                } else {
                    v
                };
                copy_short(&mut self.vertex_means[i * d..(i + 1) * d], mean);
            }
            None => {
                self.vertices.push(v);
                self.vertex_means.extend_from_slice(mean);
            }
        }
    }

    fn put_edge(&mut self, at: Option<usize>, e: EdgeEntry, mean: &[f64]) {
        let d = mean.len();
        match at {
            Some(i) => {
                let old = self.edges[i];
                self.edges[i] = if e.from_slot == UNEXPLORED {
                    EdgeEntry {
                        count: e.count,
                        ..old
                    }
                } else {
                    e
                };
                copy_short(&mut self.edge_means[i * d..(i + 1) * d], mean);
            }
            None => {
                self.edges.push(e);
                self.edge_means.extend_from_slice(mean);
            }
        }
    }

    /// Fold `later` (written on top of `self`) into `self`: its entries win.
    fn absorb(&mut self, later: &Delta, d_e: usize, d_v: usize) {
        // Slots are written once along a path, so they never collide.
        self.slots.extend_from_slice(&later.slots);
        if later.len() <= SCAN_LIMIT {
            for (i, v) in later.vertices.iter().enumerate() {
                let at = self.find_vertex(v.x);
                self.put_vertex(at, *v, &later.vertex_means[i * d_v..(i + 1) * d_v]);
            }
            for (i, e) in later.edges.iter().enumerate() {
                let at = self.find_edge(e.e);
                self.put_edge(at, *e, &later.edge_means[i * d_e..(i + 1) * d_e]);
            }
            return;
        }
        let index: HashMap<u32, usize> = self
            .vertices
            .iter()
            .enumerate()
            .map(|(i, v)| (v.x, i))
            .collect();
        for (i, v) in later.vertices.iter().enumerate() {
            let at = index.get(&v.x).copied();
            self.put_vertex(at, *v, &later.vertex_means[i * d_v..(i + 1) * d_v]);
        }
        let index: HashMap<u32, usize> = self
            .edges
            .iter()
            .enumerate()
            .map(|(i, e)| (e.e, i))
            .collect();
        for (i, e) in later.edges.iter().enumerate() {
            let at = index.get(&e.e).copied();
            self.put_edge(at, *e, &later.edge_means[i * d_e..(i + 1) * d_e]);
        }
    }

    /// Write this delta into the map (the map must be at the state it was written on).
    /// The checks are what lets a checkpoint's damaged delta be refused (the loader
    /// materialises every leaf and catches the panic) rather than corrupt a map.
    fn apply(&self, map: &mut Map, d_e: usize, d_v: usize) {
        for (i, v) in self.vertices.iter().enumerate() {
            if v.degree != 0 {
                // Created here: the next vertex, after every slot so far.
                assert!(
                    v.x == map.num_vertices() && v.offset == map.num_slots(),
                    "a delta creates a vertex out of order"
                );
                map.push_vertex(v.x, v.degree);
            } else {
                assert!(v.x < map.num_vertices(), "a delta updates a missing vertex");
            }
            map.set_vertex_stats(v.x, v.count, &self.vertex_means[i * d_v..(i + 1) * d_v]);
        }
        for s in &self.slots {
            assert!(
                s.s < map.num_slots() && s.twin < map.num_slots(),
                "a delta twins a missing slot"
            );
            map.set_slot(s.s, s.twin, s.edge);
        }
        for (i, e) in self.edges.iter().enumerate() {
            let fits = if e.from_slot == UNEXPLORED {
                e.e < map.num_edges()
            } else {
                e.e == map.num_edges()
            };
            assert!(fits, "a delta writes an edge out of order");
            map.set_edge(
                e.e,
                e.count,
                e.from_slot,
                &self.edge_means[i * d_e..(i + 1) * d_e],
            );
        }
    }
}

/// A vertex's record as a [`View`] sees it.
#[derive(Clone, Copy)]
pub(crate) struct VertexRef<'a> {
    pub degree: u32,
    pub offset: u32,
    pub count: u32,
    pub mean: &'a [f64],
}

/// An edge's record as a [`View`] sees it.
#[derive(Clone, Copy)]
pub(crate) struct EdgeRef<'a> {
    pub count: u32,
    pub mean: &'a [f64],
}

/// A node's map without writing it: its own delta over the working map positioned at its
/// parent. Lookups scan the (short) delta first.
pub(crate) struct View<'a> {
    map: &'a Map,
    over: &'a Delta,
    d_e: usize,
    d_v: usize,
}

impl<'a> View<'a> {
    #[inline]
    pub fn vertex(&self, x: u32) -> VertexRef<'a> {
        match self.over.find_vertex(x) {
            Some(i) => {
                let v = self.over.vertices[i];
                let (degree, offset) = if v.degree == 0 {
                    (self.map.degree(x), self.map.offset(x))
                } else {
                    (v.degree, v.offset)
                };
                VertexRef {
                    degree,
                    offset,
                    count: v.count,
                    mean: &self.over.vertex_means[i * self.d_v..(i + 1) * self.d_v],
                }
            }
            None => VertexRef {
                degree: self.map.degree(x),
                offset: self.map.offset(x),
                count: self.map.vertex_count(x),
                mean: self.map.vertex_mean(x),
            },
        }
    }

    #[inline]
    pub fn edge(&self, e: u32) -> EdgeRef<'a> {
        match self.over.find_edge(e) {
            Some(i) => EdgeRef {
                count: self.over.edges[i].count,
                mean: &self.over.edge_means[i * self.d_e..(i + 1) * self.d_e],
            },
            None => EdgeRef {
                count: self.map.edge_count(e),
                mean: self.map.edge_mean(e),
            },
        }
    }

    /// `(twin, edge)` of global slot `s`, `UNEXPLORED` for both when unexplored.
    #[inline]
    pub fn slot(&self, s: u32) -> (u32, u32) {
        match self.over.find_slot(s) {
            Some(e) => (e.twin, e.edge),
            None if s < self.map.num_slots() => (self.map.twin(s), self.map.slot_edge(s)),
            // A slot of a vertex the delta created and did not explore.
            None => (UNEXPLORED, UNEXPLORED),
        }
    }

    /// The vertex owning global slot `s`.
    #[inline]
    pub fn owner(&self, s: u32) -> u32 {
        if s < self.map.num_slots() {
            return self.map.owner(s);
        }
        self.over
            .vertices
            .iter()
            .find(|v| v.degree != 0 && v.offset <= s && s < v.offset + v.degree)
            .map(|v| v.x)
            .expect("a slot beyond the map belongs to a vertex the delta created")
    }
}

/// The changes of a fresh node as absolute entries, appended to `out`.
fn entries_of(node: &Node, em: &[f64], vm: &[f64], out: &mut Delta) {
    // A new edge (new vertex or closure) takes the next edge id.
    let new_edge = node.extent.edges.wrapping_sub(1);
    let revisit = |out: &mut Delta, count: u32| {
        let entry = VertexEntry {
            x: node.vertex,
            degree: 0,
            offset: 0,
            count,
        };
        let at = out.find_vertex(node.vertex);
        out.put_vertex(at, entry, vm);
    };
    let link = |out: &mut Delta, slot: u32, twin: u32| {
        out.slots.push(SlotEntry {
            s: slot,
            twin,
            edge: new_edge,
        });
        out.slots.push(SlotEntry {
            s: twin,
            twin: slot,
            edge: new_edge,
        });
        let entry = EdgeEntry {
            e: new_edge,
            count: 1,
            from_slot: slot,
        };
        out.put_edge(None, entry, em);
    };
    match node.change {
        Change::Move {
            edge,
            edge_count,
            vertex_count,
        } => {
            let entry = EdgeEntry {
                e: edge,
                count: edge_count,
                from_slot: UNEXPLORED,
            };
            let at = out.find_edge(edge);
            out.put_edge(at, entry, em);
            revisit(out, vertex_count);
        }
        Change::NewVertex { slot, degree } => {
            let offset = node.extent.slots - degree;
            let entry = VertexEntry {
                x: node.vertex,
                degree,
                offset,
                count: 1,
            };
            out.put_vertex(None, entry, vm);
            link(out, slot, offset);
        }
        Change::Closure {
            slot,
            twin,
            vertex_count,
        } => {
            link(out, slot, twin);
            revisit(out, vertex_count);
        }
        Change::Merged(_) => unreachable!("merged nodes hold their entries"),
    }
}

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
    change: Change,
}

impl Node {
    /// A node without live children yet.
    pub(crate) fn new(
        parent: Option<NodeId>,
        vertex: u32,
        arrival: u32,
        extent: Extent,
        log_lik: f64,
        change: Change,
    ) -> Self {
        Node {
            parent,
            live_children: 0,
            vertex,
            arrival,
            extent,
            log_lik,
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
        let root = Node::new(None, 0, 0, extent, 0.0, Change::Merged(Box::new(delta)));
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
            spec.log_lik,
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

struct Frame {
    node: NodeId,
    mark: Mark,
}

/// A working map and the position in the tree it holds. Reads the tree only, so one per
/// thread can walk it at once.
pub(crate) struct Cursor {
    map: Map,
    stack: Vec<Frame>,
    path: Vec<NodeId>,
    /// Stack index of each node while it is on the stack, by arena index (checked against
    /// the stack, never trusted).
    depth: Vec<u32>,
    /// Entries of a fresh node, rebuilt where they are needed.
    scratch: Delta,
    empty: Delta,
}

impl Cursor {
    /// A cursor at no node, for `tree` as it is now (its nodes must not change while the
    /// cursor is used).
    pub fn new(tree: &Tree) -> Self {
        Cursor {
            map: Map::new(tree.d_e, tree.d_v),
            stack: Vec::new(),
            path: Vec::new(),
            depth: vec![u32::MAX; tree.nodes.capacity()],
            scratch: Delta::default(),
            empty: Delta::default(),
        }
    }

    /// Forget the position, keeping the buffers, for `tree` as it is now.
    pub fn reset(&mut self, tree: &Tree) {
        self.map.clear();
        self.stack.clear();
        self.depth.resize(tree.nodes.capacity(), u32::MAX);
    }

    pub fn map(&self) -> &Map {
        &self.map
    }

    /// Position the map at `leaf`'s parent: undo up to the deepest ancestor on the stack,
    /// then apply the ancestors below it. Visiting leaves in tree order costs the size of
    /// the tree in all.
    pub fn goto_parent(&mut self, tree: &Tree, leaf: NodeId) {
        self.path.clear();
        let mut n = leaf;
        let base = loop {
            let d = self.depth[n.index()] as usize;
            if d < self.stack.len() && self.stack[d].node == n {
                break d + 1;
            }
            self.path.push(n);
            match tree.nodes[n].parent {
                Some(p) => n = p,
                None => break 0,
            }
        };
        while self.stack.len() > base {
            let frame = self.stack.pop().expect("stack holds the frames above base");
            self.map.rewind(frame.mark);
        }
        // `path` runs leaf first; apply from the top down, stopping at the leaf.
        while self.path.len() > 1 {
            let n = self.path.pop().expect("path is not empty");
            self.push(tree, n);
        }
    }

    /// Write `leaf` into the map too (after [`Cursor::goto_parent`]).
    pub fn apply_leaf(&mut self, tree: &Tree, leaf: NodeId) {
        self.push(tree, leaf);
    }

    /// `leaf`'s map as its own changes over the map at its parent (after `goto_parent`).
    pub fn view<'a>(&'a mut self, tree: &'a Tree, leaf: NodeId) -> View<'a> {
        let over = match &tree.nodes[leaf].change {
            Change::Merged(delta) => &**delta,
            _ => {
                tree.fresh_entries(leaf, &mut self.scratch);
                &self.scratch
            }
        };
        View {
            map: &self.map,
            over,
            d_e: tree.d_e,
            d_v: tree.d_v,
        }
    }

    /// The map as it is, as a view (after [`Cursor::apply_leaf`]).
    pub fn plain_view(&self) -> View<'_> {
        View {
            map: &self.map,
            over: &self.empty,
            d_e: self.map.d_e(),
            d_v: self.map.d_v(),
        }
    }

    /// Apply a node in a frame of its own.
    fn push(&mut self, tree: &Tree, id: NodeId) {
        self.depth[id.index()] = self.stack.len() as u32;
        self.stack.push(Frame {
            node: id,
            mark: self.map.mark(),
        });
        let (d_e, d_v) = (tree.d_e, tree.d_v);
        match &tree.nodes[id].change {
            Change::Merged(delta) => delta.apply(&mut self.map, d_e, d_v),
            _ => {
                tree.fresh_entries(id, &mut self.scratch);
                self.scratch.apply(&mut self.map, d_e, d_v);
            }
        }
        assert_eq!(
            self.map.extent(),
            tree.nodes[id].extent,
            "a node's map has another size than it records"
        );
    }
}
