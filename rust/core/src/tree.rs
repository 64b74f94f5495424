//! The hypothesis tree: an arena of nodes, each holding its parent's id, its state, its
//! log-likelihood and only what it changed in the map. A child shares everything else with
//! its ancestors (a persistent structure); a leaf's full map exists only while the one
//! working [`Map`] is positioned at it.
//!
//! Positioning walks the tree in leaf order (which is depth-first order, MODEL.md section
//! 6), applying the changes of branching ancestors on the way down and undoing them on the
//! way up, so one pass over all leaves costs the size of the live tree. A leaf itself is
//! not applied: its changes are an overlay that lookups consult first ([`View`]), and only
//! a leaf whose expansion needs its whole map (an unexplored departure) is written in. On
//! the way, a node with a single live child is folded into that child: chains never build
//! up, every internal node branches, and the live tree holds fewer than two nodes per leaf.

use std::collections::HashMap;

use crate::arena::{Arena, Id};
use crate::checkpoint::{Decoder, Encoder};
use crate::error::Result;
use crate::map::{copy_short, Extent, Map, Mark, UNEXPLORED};

pub type NodeId = Id<Node>;

/// What a node changed relative to its parent.
#[derive(Debug)]
pub(crate) enum Change {
    /// Moved along the explored edge `edge`; updated its statistics and the arrival vertex's.
    Move { edge: u32 },
    /// Departed by the unexplored global `slot` to a new vertex of `degree` slots.
    NewVertex { slot: u32, degree: u32 },
    /// Closed a loop: twinned the unexplored global slots `slot` and `twin`.
    Closure { slot: u32, twin: u32 },
    /// Absolute values of everything this node changed, after folding chains.
    Merged(Box<Delta>),
}

/// Absolute values written by a node: set semantics, one entry per key. Vertices it
/// creates come in increasing id order (the order they were discovered).
#[derive(Debug, Default, Clone)]
pub(crate) struct Delta {
    vertices: Vec<VertexEntry>,
    vertex_means: Vec<f64>,
    slots: Vec<SlotEntry>,
    edges: Vec<EdgeEntry>,
    edge_means: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
struct VertexEntry {
    x: u32,
    degree: u32,
    offset: u32,
    count: u32,
}

#[derive(Debug, Clone, Copy)]
struct SlotEntry {
    s: u32,
    twin: u32,
    edge: u32,
}

#[derive(Debug, Clone, Copy)]
struct EdgeEntry {
    e: u32,
    count: u32,
    from_slot: u32,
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

    /// Write a vertex entry at index `at` (an existing entry for the key) or append it.
    fn put_vertex(&mut self, at: Option<usize>, v: VertexEntry, mean: &[f64]) {
        let d = mean.len();
        match at {
            Some(i) => {
                self.vertices[i] = v;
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
                self.edges[i] = e;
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
    fn apply(&self, map: &mut Map, d_e: usize, d_v: usize) {
        for (i, v) in self.vertices.iter().enumerate() {
            if v.x >= map.num_vertices() {
                debug_assert_eq!(v.offset, map.num_slots());
                map.push_vertex(v.x, v.degree);
            }
            map.set_vertex_stats(v.x, v.count, &self.vertex_means[i * d_v..(i + 1) * d_v]);
        }
        for s in &self.slots {
            map.set_slot(s.s, s.twin, s.edge);
        }
        for (i, e) in self.edges.iter().enumerate() {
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
    pub from_slot: u32,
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
                VertexRef {
                    degree: v.degree,
                    offset: v.offset,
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
            Some(i) => {
                let r = self.over.edges[i];
                EdgeRef {
                    count: r.count,
                    from_slot: r.from_slot,
                    mean: &self.over.edge_means[i * self.d_e..(i + 1) * self.d_e],
                }
            }
            None => EdgeRef {
                count: self.map.edge_count(e),
                from_slot: self.map.edge_from_slot(e),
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
            .find(|v| v.offset <= s && s < v.offset + v.degree && v.x >= self.map.num_vertices())
            .map(|v| v.x)
            .expect("a slot beyond the map belongs to a vertex the delta created")
    }
}

/// The changes a fresh node makes, as absolute entries appended to `out`, with `base` the
/// map as its parent has it.
fn entries_of(
    base: &View<'_>,
    node: &Node,
    change: &Change,
    em: &[f64],
    vm: &[f64],
    out: &mut Delta,
) {
    // A new edge (new vertex or closure) takes the next edge id.
    let new_edge = node.extent.edges.wrapping_sub(1);
    let revisit = |out: &mut Delta, x: u32| {
        let v = base.vertex(x);
        let entry = VertexEntry {
            x,
            count: v.count + 1,
            ..v.entry(x)
        };
        let at = out.find_vertex(x);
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
    match *change {
        Change::Move { edge } => {
            let r = base.edge(edge);
            let entry = EdgeEntry {
                e: edge,
                count: r.count + 1,
                from_slot: r.from_slot,
            };
            let at = out.find_edge(edge);
            out.put_edge(at, entry, em);
            revisit(out, node.vertex);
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
        Change::Closure { slot, twin } => {
            link(out, slot, twin);
            revisit(out, node.vertex);
        }
        Change::Merged(_) => unreachable!("merged nodes hold their entries"),
    }
}

impl VertexRef<'_> {
    fn entry(&self, x: u32) -> VertexEntry {
        VertexEntry {
            x,
            degree: self.degree,
            offset: self.offset,
            count: self.count,
        }
    }
}

#[derive(Debug)]
pub struct Node {
    /// `None` for the root.
    parent: Option<NodeId>,
    /// Children alive in the tree (the next level's survivors).
    live_children: u32,
    /// Index into the traversal stack while the node is on it (checked, never trusted).
    depth: u32,
    /// State `(v, alpha)`.
    pub vertex: u32,
    pub arrival: u32,
    /// Sizes of this node's map.
    pub extent: Extent,
    pub log_lik: f64,
    change: Change,
}

impl Node {
    pub fn live_children(&self) -> u32 {
        self.live_children
    }
}

struct Frame {
    node: NodeId,
    mark: Mark,
}

/// The tree and the cursor that positions the working map at its leaves.
pub struct Tree {
    nodes: Arena<Node>,
    /// Fresh nodes' new means, `stride = d_e + d_v` values per node id: `[edge | vertex]`.
    means: Vec<f64>,
    d_e: usize,
    d_v: usize,
    root: NodeId,
    stack: Vec<Frame>,
    path: Vec<NodeId>,
    /// Entries of a fresh node, rebuilt where they are needed.
    scratch: Delta,
    empty: Delta,
}

/// Memory the tree holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Memory {
    /// Nodes alive: the leaves and their ancestors.
    pub nodes: usize,
    /// Bytes the live nodes and their deltas use.
    pub live_bytes: usize,
    /// Bytes allocated for them, including room kept for reuse (freed node slots, the
    /// growth margin of vectors); what the process holds.
    pub allocated_bytes: usize,
}

/// The parts of a child that the expansion decides.
pub(crate) struct ChildSpec<'a> {
    pub vertex: u32,
    pub arrival: u32,
    pub extent: Extent,
    pub log_lik: f64,
    pub change: Change,
    pub edge_mean: &'a [f64],
    pub vertex_mean: &'a [f64],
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
        let mut nodes = Arena::default();
        let root = nodes.alloc(Node {
            parent: None,
            live_children: 0,
            depth: u32::MAX,
            vertex: 0,
            arrival: 0,
            extent: Extent {
                vertices: 1,
                edges: 0,
                slots: degree,
            },
            log_lik: 0.0,
            change: Change::Merged(Box::new(delta)),
        });
        Tree {
            nodes,
            means: Vec::new(),
            d_e,
            d_v,
            root,
            stack: Vec::new(),
            path: Vec::new(),
            scratch: Delta::default(),
            empty: Delta::default(),
        }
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

    pub fn num_nodes(&self) -> usize {
        self.nodes.len()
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

    /// Forget the cursor: the tree is about to change shape outside a traversal.
    pub(crate) fn reset_cursor(&mut self, map: &mut Map) {
        self.stack.clear();
        map.clear();
    }

    /// Add a child of `parent`, a leaf of the current level.
    pub(crate) fn add_child(&mut self, parent: NodeId, spec: ChildSpec<'_>) -> NodeId {
        let id = self.nodes.alloc(Node {
            parent: Some(parent),
            live_children: 0,
            depth: u32::MAX,
            vertex: spec.vertex,
            arrival: spec.arrival,
            extent: spec.extent,
            log_lik: spec.log_lik,
            change: spec.change,
        });
        self.nodes[parent].live_children += 1;
        let stride = self.stride();
        let end = (id.index() + 1) * stride;
        if self.means.len() < end {
            self.means.resize(end, 0.0);
        }
        let m = &mut self.means[id.index() * stride..end];
        copy_short(&mut m[..self.d_e], spec.edge_mean);
        copy_short(&mut m[self.d_e..], spec.vertex_mean);
        id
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

    /// Position `map` at `leaf`'s parent: undo up to the deepest ancestor on the stack,
    /// then apply the branching ancestors below it, folding single-child ones into their
    /// child. Visiting leaves in tree order costs the size of the tree in all.
    pub(crate) fn goto_parent(&mut self, map: &mut Map, leaf: NodeId) {
        self.path.clear();
        let mut n = leaf;
        let base = loop {
            let node = &self.nodes[n];
            let d = node.depth as usize;
            if d < self.stack.len() && self.stack[d].node == n {
                break d + 1;
            }
            self.path.push(n);
            match node.parent {
                Some(p) => n = p,
                None => break 0,
            }
        };
        while self.stack.len() > base {
            let frame = self.stack.pop().expect("stack holds the frames above base");
            map.rewind(frame.mark);
        }
        // `path` runs leaf first; pop from the top down, stopping at the leaf.
        while self.path.len() > 1 {
            let n = self.path.pop().expect("path is not empty");
            if self.nodes[n].live_children == 1 {
                let child = *self.path.last().expect("the child is next on the path");
                self.fold(map, n, child);
            } else {
                self.push(map, n);
            }
        }
        debug_assert_eq!(self.path.as_slice(), &[leaf]);
    }

    /// Write `leaf` into the map too (after [`Tree::goto_parent`]).
    pub(crate) fn apply_leaf(&mut self, map: &mut Map, leaf: NodeId) {
        self.push(map, leaf);
    }

    /// `leaf`'s map as its own changes over the map at its parent (after `goto_parent`).
    pub(crate) fn view<'a>(&'a mut self, map: &'a Map, leaf: NodeId) -> View<'a> {
        let (d_e, d_v) = (self.d_e, self.d_v);
        if !matches!(self.nodes[leaf].change, Change::Merged(_)) {
            self.fresh_entries(map, None, leaf);
        }
        let over = match &self.nodes[leaf].change {
            Change::Merged(delta) => &**delta,
            _ => &self.scratch,
        };
        View {
            map,
            over,
            d_e,
            d_v,
        }
    }

    /// A fresh node's changes as absolute entries, in `self.scratch`: its parent's map is
    /// the working map with `over` (the parent's own changes, when it is not written in).
    fn fresh_entries(&mut self, map: &Map, over: Option<&Delta>, id: NodeId) {
        let (d_e, d_v) = (self.d_e, self.d_v);
        let stride = self.stride();
        let base = View {
            map,
            over: over.unwrap_or(&self.empty),
            d_e,
            d_v,
        };
        let node = &self.nodes[id];
        let m = &self.means[id.index() * stride..(id.index() + 1) * stride];
        let (em, vm) = m.split_at(d_e);
        self.scratch.clear();
        entries_of(&base, node, &node.change, em, vm, &mut self.scratch);
    }

    /// Apply a node in a frame of its own.
    fn push(&mut self, map: &mut Map, id: NodeId) {
        let depth = self.stack.len() as u32;
        self.stack.push(Frame {
            node: id,
            mark: map.mark(),
        });
        self.nodes[id].depth = depth;
        let (d_e, d_v) = (self.d_e, self.d_v);
        match &self.nodes[id].change {
            Change::Merged(delta) => delta.apply(map, d_e, d_v),
            _ => {
                self.fresh_entries(map, None, id);
                self.scratch.apply(map, d_e, d_v);
            }
        }
        debug_assert_eq!(map.extent(), self.nodes[id].extent);
    }

    /// Fold `parent`, which has `child` as its only live child, into `child`: the child
    /// takes the parent's place with the changes of both. The map is at the parent's
    /// parent; nothing is written to it.
    fn fold(&mut self, map: &Map, parent: NodeId, child: NodeId) {
        let (d_e, d_v) = (self.d_e, self.d_v);
        let mut delta = match std::mem::replace(
            &mut self.nodes[parent].change,
            Change::Merged(Box::default()),
        ) {
            Change::Merged(d) => d,
            fresh => {
                // Put the change back for a moment: the entries are read from the node.
                self.nodes[parent].change = fresh;
                self.fresh_entries(map, None, parent);
                Box::new(std::mem::take(&mut self.scratch))
            }
        };
        match &self.nodes[child].change {
            Change::Merged(later) => delta.absorb(later, d_e, d_v),
            _ => {
                self.fresh_entries(map, Some(&delta), child);
                delta.absorb(&self.scratch, d_e, d_v);
            }
        }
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

// Checkpoints (format in docs/checkpoint-format.md): nodes in an order where every parent
// comes before its children, renumbered from 0 (the root).
impl Tree {
    /// Write the tree; returns each live node's position in the written order, by arena
    /// index, so that the leaves can be written as positions.
    pub(crate) fn encode(&self, out: &mut Encoder) -> HashMap<usize, u32> {
        let mut order: HashMap<usize, u32> = HashMap::with_capacity(self.nodes.len());
        let mut listed = Vec::with_capacity(self.nodes.len());
        let mut chain = Vec::new();
        for id in self.nodes.ids() {
            let mut n = Some(id);
            while let Some(x) = n.filter(|x| !order.contains_key(&x.index())) {
                chain.push(x);
                n = self.nodes[x].parent;
            }
            while let Some(x) = chain.pop() {
                order.insert(x.index(), listed.len() as u32);
                listed.push(x);
            }
        }
        out.u32(self.d_e as u32);
        out.u32(listed.len() as u32);
        let stride = self.stride();
        for &id in &listed {
            let n = &self.nodes[id];
            out.u32(n.parent.map_or(u32::MAX, |p| order[&p.index()]));
            for v in [
                n.vertex,
                n.arrival,
                n.extent.vertices,
                n.extent.edges,
                n.extent.slots,
            ] {
                out.u32(v);
            }
            out.f64(n.log_lik);
            let means = || &self.means[id.index() * stride..(id.index() + 1) * stride];
            match &n.change {
                Change::Move { edge } => {
                    out.u8(0);
                    out.u32(*edge);
                    out.f64s(means());
                }
                Change::NewVertex { slot, degree } => {
                    out.u8(1);
                    out.u32(*slot);
                    out.u32(*degree);
                    out.f64s(means());
                }
                Change::Closure { slot, twin } => {
                    out.u8(2);
                    out.u32(*slot);
                    out.u32(*twin);
                    out.f64s(means());
                }
                Change::Merged(d) => {
                    out.u8(3);
                    out.u32(d.vertices.len() as u32);
                    for v in &d.vertices {
                        [v.x, v.degree, v.offset, v.count]
                            .into_iter()
                            .for_each(|x| out.u32(x));
                    }
                    out.f64s(&d.vertex_means);
                    out.u32(d.slots.len() as u32);
                    for e in &d.slots {
                        [e.s, e.twin, e.edge].into_iter().for_each(|x| out.u32(x));
                    }
                    out.u32(d.edges.len() as u32);
                    for e in &d.edges {
                        [e.e, e.count, e.from_slot]
                            .into_iter()
                            .for_each(|x| out.u32(x));
                    }
                    out.f64s(&d.edge_means);
                }
            }
        }
        order
    }

    /// Read a tree written by [`Tree::encode`]; returns it with the ids in written order.
    /// Checks what can be checked locally (parents first, sizes, ids in range); the
    /// tracker then materialises every leaf to check the maps themselves.
    pub(crate) fn decode(input: &mut Decoder<'_>, d_v: usize) -> Result<(Tree, Vec<NodeId>)> {
        let d_e = input.u32()? as usize;
        let stride = d_e + d_v;
        let n = input.count(29)?;
        if n == 0 {
            return Err(input.fail("it holds no hypothesis"));
        }
        let mut tree = Tree {
            nodes: Arena::default(),
            means: Vec::new(),
            d_e,
            d_v,
            root: Id::new(0),
            stack: Vec::new(),
            path: Vec::new(),
            scratch: Delta::default(),
            empty: Delta::default(),
        };
        let mut ids: Vec<NodeId> = Vec::with_capacity(n);
        for i in 0..n {
            let parent = input.u32()?;
            let parent = match (i, parent) {
                (0, u32::MAX) => None,
                (0, _) => return Err(input.fail("its first node is not the root")),
                (_, p) if (p as usize) < i => Some(ids[p as usize]),
                _ => return Err(input.fail("a node comes before its parent")),
            };
            let mut f = [0u32; 5];
            for x in &mut f {
                *x = input.u32()?;
            }
            let extent = Extent {
                vertices: f[2],
                edges: f[3],
                slots: f[4],
            };
            let log_lik = input.f64()?;
            let mut fresh_means = None;
            let change = match input.u8()? {
                0 => Change::Move { edge: input.u32()? },
                1 => Change::NewVertex {
                    slot: input.u32()?,
                    degree: input.u32()?,
                },
                2 => Change::Closure {
                    slot: input.u32()?,
                    twin: input.u32()?,
                },
                3 => {
                    let mut d = Delta::default();
                    for _ in 0..input.count(16)? {
                        let mut v = [0u32; 4];
                        for x in &mut v {
                            *x = input.u32()?;
                        }
                        d.vertices.push(VertexEntry {
                            x: v[0],
                            degree: v[1],
                            offset: v[2],
                            count: v[3],
                        });
                    }
                    d.vertex_means = input.f64s(d.vertices.len() * d_v)?;
                    for _ in 0..input.count(12)? {
                        let (a, b, c) = (input.u32()?, input.u32()?, input.u32()?);
                        d.slots.push(SlotEntry {
                            s: a,
                            twin: b,
                            edge: c,
                        });
                    }
                    for _ in 0..input.count(12)? {
                        let (a, b, c) = (input.u32()?, input.u32()?, input.u32()?);
                        d.edges.push(EdgeEntry {
                            e: a,
                            count: b,
                            from_slot: c,
                        });
                    }
                    d.edge_means = input.f64s(d.edges.len() * d_e)?;
                    check_delta(&d, extent).map_err(|what| input.fail(what))?;
                    Change::Merged(Box::new(d))
                }
                _ => return Err(input.fail("a node has an unknown kind of change")),
            };
            if !matches!(change, Change::Merged(_)) {
                fresh_means = Some(input.f64s(stride)?);
                let Some(p) = parent else {
                    return Err(input.fail("the root is not a merged node"));
                };
                check_fresh(&change, extent, tree.nodes[p].extent)
                    .map_err(|what| input.fail(what))?;
            }
            if f[0] >= extent.vertices {
                return Err(input.fail("a node's vertex is outside its map"));
            }
            let id = tree.nodes.alloc(Node {
                parent,
                live_children: 0,
                depth: u32::MAX,
                vertex: f[0],
                arrival: f[1],
                extent,
                log_lik,
                change,
            });
            if let Some(p) = parent {
                tree.nodes[p].live_children += 1;
            }
            if let Some(m) = fresh_means {
                let end = (id.index() + 1) * stride;
                if tree.means.len() < end {
                    tree.means.resize(end, 0.0);
                }
                tree.means[id.index() * stride..end].copy_from_slice(&m);
            }
            ids.push(id);
        }
        tree.root = ids[0];
        Ok((tree, ids))
    }
}

/// A fresh node's change must fit its parent's map and its own size.
fn check_fresh(
    change: &Change,
    ext: Extent,
    parent: Extent,
) -> std::result::Result<(), &'static str> {
    let ok = match *change {
        Change::Move { edge } => edge < parent.edges && ext == parent,
        Change::NewVertex { slot, degree } => {
            slot < parent.slots
                && degree >= 1
                && ext.vertices == parent.vertices + 1
                && ext.edges == parent.edges + 1
                && Some(ext.slots) == parent.slots.checked_add(degree)
        }
        Change::Closure { slot, twin } => {
            slot < parent.slots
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

/// A merged delta's ids must lie in its node's map.
fn check_delta(d: &Delta, ext: Extent) -> std::result::Result<(), &'static str> {
    let vertices_ok = d.vertices.iter().all(|v| {
        v.x < ext.vertices
            && v.degree >= 1
            && v.count >= 1
            && v.offset
                .checked_add(v.degree)
                .is_some_and(|end| end <= ext.slots)
    });
    let slots_ok = d
        .slots
        .iter()
        .all(|s| s.s < ext.slots && s.twin < ext.slots && s.edge < ext.edges);
    let edges_ok = d
        .edges
        .iter()
        .all(|e| e.e < ext.edges && e.count >= 1 && e.from_slot < ext.slots);
    (vertices_ok && slots_ok && edges_ok)
        .then_some(())
        .ok_or("a node's changes lie outside its map")
}
