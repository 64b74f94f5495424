//! The hypothesis tree: an arena of nodes, each holding its parent's id, its state, its
//! log-likelihood and only what it changed in the map. A child shares everything else with
//! its ancestors (a persistent structure); a leaf's full map exists only while the one
//! working [`Map`] is positioned at it.
//!
//! Positioning walks the tree in leaf order (which is depth-first order, MODEL.md section
//! 6), applying changes on the way down and undoing them on the way up, so one pass over
//! all leaves costs the size of the live tree. On the way, a node with a single live child
//! is merged into that child: chains never build up, every internal node branches, and the
//! live tree holds fewer than two nodes per leaf.

use crate::arena::{Arena, Id};
use crate::map::{copy_short, Extent, Map, Mark, Writer, NO_ENTRY};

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
    /// Absolute values of everything this node changed, after merging chains.
    Merged(Box<Delta>),
}

/// Absolute values written by a node: set semantics, one entry per key.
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

impl Delta {
    fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.vertices.capacity() * size_of::<VertexEntry>()
            + self.slots.capacity() * size_of::<SlotEntry>()
            + self.edges.capacity() * size_of::<EdgeEntry>()
            + (self.vertex_means.capacity() + self.edge_means.capacity()) * 8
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
        }
    }

    pub fn root(&self) -> NodeId {
        self.root
    }

    /// The edge dimension; fixed by the first step when the edge noise did not fix it.
    pub(crate) fn set_edge_dim(&mut self, d_e: usize) {
        debug_assert_eq!(self.nodes.len(), 1, "only the root may exist");
        self.d_e = d_e;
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

    /// Bytes the tree holds: node table, fresh means and merged deltas.
    pub fn heap_bytes(&self) -> usize {
        let mut b = self.nodes.table_bytes() + self.means.capacity() * 8;
        // Walking all nodes is a query, not part of a step.
        for n in self.nodes.iter() {
            if let Change::Merged(d) = &n.change {
                b += std::mem::size_of::<Delta>() + d.heap_bytes();
            }
        }
        b
    }

    /// Forget the cursor: the tree is about to change shape outside a traversal.
    pub(crate) fn reset_cursor(&mut self, map: &mut Map) {
        self.stack.clear();
        map.clear();
    }

    /// Add a child of `parent` (which must be the leaf the map is positioned at).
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

    /// Position `map` at `leaf`: undo up to the deepest ancestor on the stack, then apply
    /// down. Visiting leaves in tree order costs the size of the tree in all.
    pub(crate) fn goto(&mut self, map: &mut Map, leaf: NodeId) {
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
        while let Some(id) = self.path.pop() {
            self.push(map, id);
        }
    }

    fn push(&mut self, map: &mut Map, id: NodeId) {
        if let Some(top) = self.stack.last() {
            let p = top.node;
            debug_assert!(self.nodes[id].parent == Some(p));
            if self.nodes[p].live_children == 1 {
                self.merge_into_parent(map, p, id);
                return;
            }
        }
        let depth = self.stack.len() as u32;
        self.stack.push(Frame {
            node: id,
            mark: map.mark(),
        });
        let node = &mut self.nodes[id];
        node.depth = depth;
        if node.live_children == 1 && !matches!(node.change, Change::Merged(_)) {
            // Its only child comes next on this path and will be merged into it.
            self.apply_as_merged(map, id, depth);
        } else {
            self.apply_own(map, id, depth);
        }
        debug_assert_eq!(map.extent(), self.nodes[id].extent);
    }

    /// Write a node's own change into the map, in its own frame at `depth`.
    fn apply_own(&mut self, map: &mut Map, id: NodeId, depth: u32) {
        let stride = self.stride();
        let node = &self.nodes[id];
        match &node.change {
            Change::Merged(delta) => {
                for (i, v) in delta.vertices.iter().enumerate() {
                    if v.x >= map.num_vertices() {
                        map.push_vertex(v.x, v.degree);
                    }
                    let mean = &delta.vertex_means[i * self.d_v..(i + 1) * self.d_v];
                    let w = Writer {
                        depth,
                        entry: i as u32,
                    };
                    map.set_vertex_stats(v.x, v.count, mean, w);
                }
                for s in &delta.slots {
                    map.set_slot(s.s, s.twin, s.edge);
                }
                for (i, e) in delta.edges.iter().enumerate() {
                    let mean = &delta.edge_means[i * self.d_e..(i + 1) * self.d_e];
                    let w = Writer {
                        depth,
                        entry: i as u32,
                    };
                    map.set_edge(e.e, e.count, e.from_slot, mean, w);
                }
            }
            fresh => {
                let m = &self.means[id.index() * stride..(id.index() + 1) * stride];
                let (em, vm) = m.split_at(self.d_e);
                let w = Writer {
                    depth,
                    entry: NO_ENTRY,
                };
                apply_fresh(map, node, fresh, em, vm, |map, op| op.write(map, w));
            }
        }
    }

    /// Apply a fresh node that is about to become a merge target, writing its values as
    /// absolute entries of a new delta (nothing at `depth` is in any delta yet).
    fn apply_as_merged(&mut self, map: &mut Map, id: NodeId, depth: u32) {
        let mut delta = Delta::default();
        let stride = self.stride();
        let node = &self.nodes[id];
        let m = &self.means[id.index() * stride..(id.index() + 1) * stride];
        let (em, vm) = m.split_at(self.d_e);
        apply_fresh(map, node, &node.change, em, vm, |map, op| {
            op.absorb(map, &mut delta, depth)
        });
        self.nodes[id].change = Change::Merged(Box::new(delta));
    }

    /// Apply `child` as part of its parent's frame (the stack's top), fold its change into
    /// the parent's delta, and let the child take the parent's place in the tree.
    fn merge_into_parent(&mut self, map: &mut Map, parent: NodeId, child: NodeId) {
        let depth = (self.stack.len() - 1) as u32;
        let Change::Merged(mut delta) = std::mem::replace(
            &mut self.nodes[parent].change,
            Change::Merged(Box::default()),
        ) else {
            unreachable!("a node with one child is made merged when pushed");
        };
        let stride = self.stride();
        let node = &self.nodes[child];
        match &node.change {
            Change::Merged(src) => {
                for (i, v) in src.vertices.iter().enumerate() {
                    let mean = &src.vertex_means[i * self.d_v..(i + 1) * self.d_v];
                    Op::Vertex {
                        x: v.x,
                        push_degree: (v.x >= map.num_vertices()).then_some(v.degree),
                        count: v.count,
                        mean,
                    }
                    .absorb(map, &mut delta, depth);
                }
                for s in &src.slots {
                    Op::Slot {
                        s: s.s,
                        twin: s.twin,
                        edge: s.edge,
                    }
                    .absorb(map, &mut delta, depth);
                }
                for (i, e) in src.edges.iter().enumerate() {
                    let mean = &src.edge_means[i * self.d_e..(i + 1) * self.d_e];
                    Op::Edge {
                        e: e.e,
                        count: e.count,
                        from_slot: e.from_slot,
                        mean,
                    }
                    .absorb(map, &mut delta, depth);
                }
            }
            fresh => {
                let m = &self.means[child.index() * stride..(child.index() + 1) * stride];
                let (em, vm) = m.split_at(self.d_e);
                apply_fresh(map, node, fresh, em, vm, |map, op| {
                    op.absorb(map, &mut delta, depth)
                });
            }
        }
        debug_assert_eq!(map.extent(), self.nodes[child].extent);
        let grandparent = self.nodes[parent].parent;
        {
            let c = &mut self.nodes[child];
            c.change = Change::Merged(delta);
            c.parent = grandparent;
            c.depth = depth;
        }
        self.stack.last_mut().expect("parent is on the stack").node = child;
        self.nodes[parent].live_children = 0;
        self.nodes.free(parent);
        if self.root == parent {
            self.root = child;
        }
    }
}

/// One write to the map, as a fresh node or a delta describes it.
enum Op<'a> {
    Vertex {
        x: u32,
        /// `Some(degree)` when the write creates the vertex.
        push_degree: Option<u32>,
        count: u32,
        mean: &'a [f64],
    },
    Slot {
        s: u32,
        twin: u32,
        edge: u32,
    },
    Edge {
        e: u32,
        count: u32,
        from_slot: u32,
        mean: &'a [f64],
    },
}

impl Op<'_> {
    fn write(&self, map: &mut Map, w: Writer) {
        match *self {
            Op::Vertex {
                x,
                push_degree,
                count,
                mean,
            } => {
                if let Some(d) = push_degree {
                    map.push_vertex(x, d);
                }
                map.set_vertex_stats(x, count, mean, w);
            }
            Op::Slot { s, twin, edge } => map.set_slot(s, twin, edge),
            Op::Edge {
                e,
                count,
                from_slot,
                mean,
            } => map.set_edge(e, count, from_slot, mean, w),
        }
    }

    /// Write into the map within the frame at `depth` and fold into that frame's `delta`:
    /// overwrite the entry the frame already holds for the key, or append one.
    fn absorb(&self, map: &mut Map, delta: &mut Delta, depth: u32) {
        match *self {
            Op::Vertex {
                x,
                push_degree,
                count,
                mean,
            } => {
                if let Some(d) = push_degree {
                    map.push_vertex(x, d);
                }
                let old = map.vertex_writer(x);
                let entry = if push_degree.is_none() && old.depth == depth && old.entry != NO_ENTRY
                {
                    let i = old.entry as usize;
                    delta.vertices[i].count = count;
                    let d_v = mean.len();
                    copy_short(&mut delta.vertex_means[i * d_v..(i + 1) * d_v], mean);
                    old.entry
                } else {
                    let i = delta.vertices.len() as u32;
                    delta.vertices.push(VertexEntry {
                        x,
                        degree: map.degree(x),
                        count,
                    });
                    delta.vertex_means.extend_from_slice(mean);
                    i
                };
                map.set_vertex_stats(x, count, mean, Writer { depth, entry });
            }
            Op::Slot { s, twin, edge } => {
                delta.slots.push(SlotEntry { s, twin, edge });
                map.set_slot(s, twin, edge);
            }
            Op::Edge {
                e,
                count,
                from_slot,
                mean,
            } => {
                let is_new = e >= map.num_edges();
                let old = if is_new {
                    None
                } else {
                    Some(map.edge_writer(e))
                };
                let entry = match old {
                    Some(w) if w.depth == depth && w.entry != NO_ENTRY => {
                        let i = w.entry as usize;
                        delta.edges[i].count = count;
                        delta.edges[i].from_slot = from_slot;
                        let d_e = mean.len();
                        copy_short(&mut delta.edge_means[i * d_e..(i + 1) * d_e], mean);
                        w.entry
                    }
                    _ => {
                        let i = delta.edges.len() as u32;
                        delta.edges.push(EdgeEntry {
                            e,
                            count,
                            from_slot,
                        });
                        delta.edge_means.extend_from_slice(mean);
                        i
                    }
                };
                map.set_edge(e, count, from_slot, mean, Writer { depth, entry });
            }
        }
    }
}

/// The writes a fresh node makes, in order, with the map positioned at its parent.
fn apply_fresh(
    map: &mut Map,
    node: &Node,
    change: &Change,
    edge_mean: &[f64],
    vertex_mean: &[f64],
    mut sink: impl FnMut(&mut Map, Op<'_>),
) {
    // A new edge (new vertex or closure) takes the next edge id.
    let new_edge = node.extent.edges.wrapping_sub(1);
    match *change {
        Change::Move { edge } => {
            let (count, from_slot) = (map.edge_count(edge) + 1, map.edge_from_slot(edge));
            sink(
                map,
                Op::Edge {
                    e: edge,
                    count,
                    from_slot,
                    mean: edge_mean,
                },
            );
            let count = map.vertex_count(node.vertex) + 1;
            sink(
                map,
                Op::Vertex {
                    x: node.vertex,
                    push_degree: None,
                    count,
                    mean: vertex_mean,
                },
            );
        }
        Change::NewVertex { slot, degree } => {
            let s0 = map.num_slots();
            sink(
                map,
                Op::Vertex {
                    x: node.vertex,
                    push_degree: Some(degree),
                    count: 1,
                    mean: vertex_mean,
                },
            );
            link(map, slot, s0, new_edge, edge_mean, &mut sink);
        }
        Change::Closure { slot, twin } => {
            link(map, slot, twin, new_edge, edge_mean, &mut sink);
            let count = map.vertex_count(node.vertex) + 1;
            sink(
                map,
                Op::Vertex {
                    x: node.vertex,
                    push_degree: None,
                    count,
                    mean: vertex_mean,
                },
            );
        }
        Change::Merged(_) => unreachable!("merged nodes are applied from their entries"),
    }
}

/// Twin two unexplored slots along a new edge departed by `slot`.
fn link(
    map: &mut Map,
    slot: u32,
    twin: u32,
    edge: u32,
    mean: &[f64],
    sink: &mut impl FnMut(&mut Map, Op<'_>),
) {
    sink(
        map,
        Op::Slot {
            s: slot,
            twin,
            edge,
        },
    );
    sink(
        map,
        Op::Slot {
            s: twin,
            twin: slot,
            edge,
        },
    );
    sink(
        map,
        Op::Edge {
            e: edge,
            count: 1,
            from_slot: slot,
            mean,
        },
    );
}
