//! What a node changed in the map, as absolute values: a fresh node's [`Change`] (one move,
//! new vertex or closure), read in place ([`Fresh`]), and the delta a folded node holds in
//! the tree's [`Pool`], read in place too ([`DeltaRef`]); with how deltas are folded into
//! one another ([`Delta`], the scratch a fold builds in) and written into a working map.
//!
//! Entries are flat `u32` records (a vertex is `[x, degree, offset, count]`, a slot
//! `[s, twin, edge]`, an edge `[e, count, from_slot]`), so that every merged node's delta
//! lives in one shared array instead of five heap vectors of its own.

use std::collections::HashMap;

use super::Node;
use crate::arena::shrink_slack;
use crate::map::{copy_short, extend_short, Map, UNEXPLORED};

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
    /// Everything this node changed, after folding chains: a delta in the tree's pool.
    Merged(Pooled),
}

/// Where a merged node's delta starts in the [`Pool`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Pooled(u32);

const VERTEX: usize = 4;
const SLOT: usize = 3;
const EDGE: usize = 3;
/// A pooled delta's header: its vertex, slot and edge entry counts, where its means start
/// in the means array, and its node's arena index.
const HEADER: usize = 5;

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

/// Absolute values written by a node, borrowed: set semantics, one entry per key. Vertices
/// it creates come in increasing id order (the order they were discovered). An entry for
/// an element that exists below the node carries only statistics: a vertex's `degree` is
/// 0 and an edge's `from_slot` is `UNEXPLORED`, since those never change once created.
#[derive(Clone, Copy, Default)]
pub(crate) struct DeltaRef<'a> {
    vertices: &'a [u32],
    /// `d_v` values per vertex entry.
    vertex_means: &'a [f64],
    slots: &'a [u32],
    edges: &'a [u32],
    /// `d_e` values per edge entry.
    edge_means: &'a [f64],
}

/// Folding a delta with more entries than this into another indexes the target first.
const SCAN_LIMIT: usize = 16;

fn vertex_of(r: &[u32]) -> VertexEntry {
    VertexEntry {
        x: r[0],
        degree: r[1],
        offset: r[2],
        count: r[3],
    }
}

impl<'a> DeltaRef<'a> {
    fn len(&self) -> usize {
        (self.vertices.len() / VERTEX) + (self.slots.len() / SLOT) + (self.edges.len() / EDGE)
    }

    pub(crate) fn vertices(&self) -> impl Iterator<Item = VertexEntry> + 'a {
        self.vertices.chunks_exact(VERTEX).map(vertex_of)
    }

    pub(crate) fn slots(&self) -> impl Iterator<Item = SlotEntry> + 'a {
        self.slots.chunks_exact(SLOT).map(|r| SlotEntry {
            s: r[0],
            twin: r[1],
            edge: r[2],
        })
    }

    pub(crate) fn edges(&self) -> impl Iterator<Item = EdgeEntry> + 'a {
        self.edges.chunks_exact(EDGE).map(|r| EdgeEntry {
            e: r[0],
            count: r[1],
            from_slot: r[2],
        })
    }

    pub(crate) fn vertex_means(&self) -> &'a [f64] {
        self.vertex_means
    }

    pub(crate) fn edge_means(&self) -> &'a [f64] {
        self.edge_means
    }

    #[inline]
    fn find_vertex(&self, x: u32) -> Option<usize> {
        self.vertices.chunks_exact(VERTEX).position(|v| v[0] == x)
    }

    #[inline]
    fn find_edge(&self, e: u32) -> Option<usize> {
        self.edges.chunks_exact(EDGE).position(|v| v[0] == e)
    }

    /// The entry for vertex `x`, with its mean.
    #[inline]
    pub(super) fn vertex(&self, x: u32, d_v: usize) -> Option<(VertexEntry, &'a [f64])> {
        let i = self.find_vertex(x)?;
        let v = vertex_of(&self.vertices[i * VERTEX..(i + 1) * VERTEX]);
        Some((v, &self.vertex_means[i * d_v..(i + 1) * d_v]))
    }

    /// The count and mean of edge `e`.
    #[inline]
    pub(super) fn edge(&self, e: u32, d_e: usize) -> Option<(u32, &'a [f64])> {
        let i = self.find_edge(e)?;
        let count = self.edges[i * EDGE + 1];
        Some((count, &self.edge_means[i * d_e..(i + 1) * d_e]))
    }

    /// `(twin, edge)` of slot `s`.
    #[inline]
    pub(super) fn slot(&self, s: u32) -> Option<(u32, u32)> {
        self.slots
            .chunks_exact(SLOT)
            .find(|r| r[0] == s)
            .map(|r| (r[1], r[2]))
    }

    /// The vertex this delta created that owns slot `s`.
    pub(super) fn created_owner(&self, s: u32) -> Option<u32> {
        self.vertices()
            .find(|v| v.degree != 0 && v.offset <= s && s < v.offset + v.degree)
            .map(|v| v.x)
    }

    /// Write this delta into the map (the map must be at the state it was written on).
    /// The checks are what lets a checkpoint's damaged delta be refused (the loader
    /// materialises every leaf and catches the panic) rather than corrupt a map.
    pub(super) fn apply(&self, map: &mut Map, d_e: usize, d_v: usize) {
        // Each record beside its mean, so that the loops index nothing.
        let vertex_means = rows(self.vertex_means, d_v, self.vertices.len() / VERTEX);
        for (r, mean) in self.vertices.chunks_exact(VERTEX).zip(vertex_means) {
            let v = vertex_of(r);
            if v.degree != 0 {
                create_vertex(map, v.x, v.offset, v.degree);
            } else {
                assert!(v.x < map.num_vertices(), "a delta updates a missing vertex");
            }
            map.set_vertex_stats(v.x, v.count, mean);
        }
        for r in self.slots.chunks_exact(SLOT) {
            twin_slot(map, r[0], r[1], r[2]);
        }
        let edge_means = rows(self.edge_means, d_e, self.edges.len() / EDGE);
        for (e, mean) in self.edges().zip(edge_means) {
            write_edge(map, e, mean);
        }
    }
}

/// The means of `n` entries, `d` values each, checked whole. `d` is 0 only for edges before
/// the first step fixes their dimension, when there are none.
fn rows(means: &[f64], d: usize, n: usize) -> std::slice::ChunksExact<'_, f64> {
    assert!(
        means.len() == n * d && (d > 0 || n == 0),
        "a delta has a mean per entry"
    );
    means.chunks_exact(d.max(1))
}

/// Create vertex `x` (the next one, after every slot so far).
#[inline(always)]
fn create_vertex(map: &mut Map, x: u32, offset: u32, degree: u32) {
    assert!(
        x == map.num_vertices() && offset == map.num_slots(),
        "a delta creates a vertex out of order"
    );
    map.push_vertex(x, degree);
}

#[inline(always)]
fn twin_slot(map: &mut Map, s: u32, twin: u32, edge: u32) {
    assert!(
        s < map.num_slots() && twin < map.num_slots(),
        "a delta twins a missing slot"
    );
    map.set_slot(s, twin, edge);
}

#[inline(always)]
fn write_edge(map: &mut Map, e: EdgeEntry, mean: &[f64]) {
    let fits = if e.from_slot == UNEXPLORED {
        e.e < map.num_edges()
    } else {
        e.e == map.num_edges()
    };
    assert!(fits, "a delta writes an edge out of order");
    map.set_edge(e.e, e.count, e.from_slot, mean);
}

/// A fresh node's change read in place, with its new means: the same lookups and writes as
/// the entries it stands for (one vertex, at most one edge and two slots).
#[derive(Clone, Copy)]
pub(crate) struct Fresh<'a> {
    node: &'a Node,
    em: &'a [f64],
    vm: &'a [f64],
}

impl<'a> Fresh<'a> {
    pub(super) fn new(node: &'a Node, em: &'a [f64], vm: &'a [f64]) -> Self {
        debug_assert!(!matches!(node.change, Change::Merged(_)));
        Fresh { node, em, vm }
    }

    /// A new edge (new vertex or closure) takes the next edge id.
    fn new_edge(&self) -> u32 {
        self.node.extent.edges.wrapping_sub(1)
    }

    /// The vertex entry.
    fn vertex_entry(&self) -> VertexEntry {
        let x = self.node.vertex;
        let (degree, offset, count) = match self.node.change {
            Change::Move { vertex_count, .. } | Change::Closure { vertex_count, .. } => {
                (0, 0, vertex_count)
            }
            Change::NewVertex { degree, .. } => (degree, self.node.extent.slots - degree, 1),
            Change::Merged(_) => unreachable!("a fresh node"),
        };
        VertexEntry {
            x,
            degree,
            offset,
            count,
        }
    }

    /// The edge entry, and the two slot entries of a new edge.
    fn edge_and_slots(&self) -> (EdgeEntry, Option<[SlotEntry; 2]>) {
        let link = |slot, twin| {
            let edge = self.new_edge();
            let e = EdgeEntry {
                e: edge,
                count: 1,
                from_slot: slot,
            };
            let s = [
                SlotEntry {
                    s: slot,
                    twin,
                    edge,
                },
                SlotEntry {
                    s: twin,
                    twin: slot,
                    edge,
                },
            ];
            (e, Some(s))
        };
        match self.node.change {
            Change::Move {
                edge, edge_count, ..
            } => (
                EdgeEntry {
                    e: edge,
                    count: edge_count,
                    from_slot: UNEXPLORED,
                },
                None,
            ),
            Change::NewVertex { slot, degree } => link(slot, self.node.extent.slots - degree),
            Change::Closure { slot, twin, .. } => link(slot, twin),
            Change::Merged(_) => unreachable!("a fresh node"),
        }
    }

    #[inline]
    pub(super) fn vertex(&self, x: u32) -> Option<(VertexEntry, &'a [f64])> {
        (x == self.node.vertex).then(|| (self.vertex_entry(), self.vm))
    }

    #[inline]
    pub(super) fn edge(&self, e: u32) -> Option<(u32, &'a [f64])> {
        match self.node.change {
            Change::Move {
                edge, edge_count, ..
            } => (e == edge).then_some((edge_count, self.em)),
            _ => (e == self.new_edge()).then_some((1, self.em)),
        }
    }

    #[inline]
    pub(super) fn slot(&self, s: u32) -> Option<(u32, u32)> {
        let (slot, twin) = match self.node.change {
            Change::NewVertex { slot, degree } => (slot, self.node.extent.slots - degree),
            Change::Closure { slot, twin, .. } => (slot, twin),
            _ => return None,
        };
        if s == slot {
            Some((twin, self.new_edge()))
        } else if s == twin {
            Some((slot, self.new_edge()))
        } else {
            None
        }
    }

    pub(super) fn created_owner(&self, s: u32) -> Option<u32> {
        let v = self.vertex_entry();
        (v.degree != 0 && v.offset <= s && s < v.offset + v.degree).then_some(v.x)
    }

    /// Write the change into the map, in the order (vertex, slots, edge) and with the
    /// checks of a delta holding its entries.
    pub(super) fn apply(&self, map: &mut Map) {
        let v = self.vertex_entry();
        if v.degree != 0 {
            create_vertex(map, v.x, v.offset, v.degree);
        } else {
            assert!(v.x < map.num_vertices(), "a delta updates a missing vertex");
        }
        map.set_vertex_stats(v.x, v.count, self.vm);
        let (e, slots) = self.edge_and_slots();
        for s in slots.iter().flatten() {
            twin_slot(map, s.s, s.twin, s.edge);
        }
        write_edge(map, e, self.em);
    }

    /// Append this change's entries to `out`, as written on top of it.
    pub(super) fn append_to(&self, out: &mut Delta) {
        let (e, slots) = self.edge_and_slots();
        if let Some(slots) = slots {
            for s in slots {
                out.slots.extend_from_slice(&[s.s, s.twin, s.edge]);
            }
        }
        // A new edge or vertex is not in `out`: only a revisit looks for its entry.
        let at = if e.from_slot == UNEXPLORED {
            out.as_ref().find_edge(e.e)
        } else {
            None
        };
        out.put_edge(at, e, self.em);
        let v = self.vertex_entry();
        let at = if v.degree == 0 {
            out.as_ref().find_vertex(v.x)
        } else {
            None
        };
        out.put_vertex(at, v, self.vm);
    }
}

/// A node's entries, read in place: pooled, or a fresh node's change.
#[derive(Clone, Copy)]
pub(crate) enum Entries<'a> {
    Pooled(DeltaRef<'a>),
    Fresh(Fresh<'a>),
}

impl<'a> Entries<'a> {
    #[inline]
    pub(super) fn vertex(&self, x: u32, d_v: usize) -> Option<(VertexEntry, &'a [f64])> {
        match self {
            Entries::Pooled(d) => d.vertex(x, d_v),
            Entries::Fresh(f) => f.vertex(x),
        }
    }

    #[inline]
    pub(super) fn edge(&self, e: u32, d_e: usize) -> Option<(u32, &'a [f64])> {
        match self {
            Entries::Pooled(d) => d.edge(e, d_e),
            Entries::Fresh(f) => f.edge(e),
        }
    }

    #[inline]
    pub(super) fn slot(&self, s: u32) -> Option<(u32, u32)> {
        match self {
            Entries::Pooled(d) => d.slot(s),
            Entries::Fresh(f) => f.slot(s),
        }
    }

    pub(super) fn created_owner(&self, s: u32) -> Option<u32> {
        match self {
            Entries::Pooled(d) => d.created_owner(s),
            Entries::Fresh(f) => f.created_owner(s),
        }
    }

    #[inline]
    pub(super) fn apply(&self, map: &mut Map, d_e: usize, d_v: usize) {
        match self {
            Entries::Pooled(d) => d.apply(map, d_e, d_v),
            Entries::Fresh(f) => f.apply(map),
        }
    }

    /// Fold these entries (written on top of `out`) into `out`.
    pub(super) fn fold_into(&self, out: &mut Delta, d_e: usize, d_v: usize) {
        match self {
            Entries::Pooled(d) => out.absorb(d, d_e, d_v),
            Entries::Fresh(f) => f.append_to(out),
        }
    }
}

/// An owned delta, the scratch a fold builds in and what a checkpoint's delta is read
/// into: the flat records of [`DeltaRef`].
#[derive(Debug, Default, Clone)]
pub(crate) struct Delta {
    vertices: Vec<u32>,
    vertex_means: Vec<f64>,
    slots: Vec<u32>,
    edges: Vec<u32>,
    edge_means: Vec<f64>,
}

impl Delta {
    pub(super) fn clear(&mut self) {
        self.vertices.clear();
        self.vertex_means.clear();
        self.slots.clear();
        self.edges.clear();
        self.edge_means.clear();
    }

    pub(super) fn heap_bytes(&self) -> usize {
        use crate::arena::heap_bytes;
        heap_bytes(&self.vertices)
            + heap_bytes(&self.vertex_means)
            + heap_bytes(&self.slots)
            + heap_bytes(&self.edges)
            + heap_bytes(&self.edge_means)
    }

    pub(crate) fn as_ref(&self) -> DeltaRef<'_> {
        DeltaRef {
            vertices: &self.vertices,
            vertex_means: &self.vertex_means,
            slots: &self.slots,
            edges: &self.edges,
            edge_means: &self.edge_means,
        }
    }

    /// Append entries (for a checkpoint's delta, read in order).
    pub(crate) fn push_vertex(&mut self, v: VertexEntry) {
        self.vertices
            .extend_from_slice(&[v.x, v.degree, v.offset, v.count]);
    }

    pub(crate) fn push_slot(&mut self, s: SlotEntry) {
        self.slots.extend_from_slice(&[s.s, s.twin, s.edge]);
    }

    pub(crate) fn push_edge(&mut self, e: EdgeEntry) {
        self.edges.extend_from_slice(&[e.e, e.count, e.from_slot]);
    }

    pub(crate) fn set_means(&mut self, vertex_means: Vec<f64>, edge_means: Vec<f64>) {
        self.vertex_means = vertex_means;
        self.edge_means = edge_means;
    }

    /// Write a vertex entry at index `at` (an existing entry for the key, whose structure a
    /// statistics-only entry keeps) or append it.
    fn put_vertex(&mut self, at: Option<usize>, v: VertexEntry, mean: &[f64]) {
        let d = mean.len();
        match at {
            Some(i) => {
                let r = &mut self.vertices[i * VERTEX..(i + 1) * VERTEX];
                if v.degree == 0 {
                    r[3] = v.count;
                } else {
                    r.copy_from_slice(&[v.x, v.degree, v.offset, v.count]);
                }
                copy_short(&mut self.vertex_means[i * d..(i + 1) * d], mean);
            }
            None => {
                self.push_vertex(v);
                extend_short(&mut self.vertex_means, mean);
            }
        }
    }

    fn put_edge(&mut self, at: Option<usize>, e: EdgeEntry, mean: &[f64]) {
        let d = mean.len();
        match at {
            Some(i) => {
                let r = &mut self.edges[i * EDGE..(i + 1) * EDGE];
                if e.from_slot == UNEXPLORED {
                    r[1] = e.count;
                } else {
                    r.copy_from_slice(&[e.e, e.count, e.from_slot]);
                }
                copy_short(&mut self.edge_means[i * d..(i + 1) * d], mean);
            }
            None => {
                self.push_edge(e);
                extend_short(&mut self.edge_means, mean);
            }
        }
    }

    /// Copy `d`'s entries into this (empty) delta.
    pub(super) fn copy_from(&mut self, d: &DeltaRef<'_>) {
        extend_short(&mut self.vertices, d.vertices);
        extend_short(&mut self.vertex_means, d.vertex_means);
        extend_short(&mut self.slots, d.slots);
        extend_short(&mut self.edges, d.edges);
        extend_short(&mut self.edge_means, d.edge_means);
    }

    /// Fold `later` (written on top of `self`) into `self`: its entries win.
    fn absorb(&mut self, later: &DeltaRef<'_>, d_e: usize, d_v: usize) {
        // Slots are written once along a path, so they never collide.
        extend_short(&mut self.slots, later.slots);
        if later.len() <= SCAN_LIMIT {
            for (i, v) in later.vertices().enumerate() {
                let at = self.as_ref().find_vertex(v.x);
                self.put_vertex(at, v, &later.vertex_means[i * d_v..(i + 1) * d_v]);
            }
            for (i, e) in later.edges().enumerate() {
                let at = self.as_ref().find_edge(e.e);
                self.put_edge(at, e, &later.edge_means[i * d_e..(i + 1) * d_e]);
            }
            return;
        }
        let index: HashMap<u32, usize> = self
            .as_ref()
            .vertices()
            .enumerate()
            .map(|(i, v)| (v.x, i))
            .collect();
        for (i, v) in later.vertices().enumerate() {
            let at = index.get(&v.x).copied();
            self.put_vertex(at, v, &later.vertex_means[i * d_v..(i + 1) * d_v]);
        }
        let index: HashMap<u32, usize> = self
            .as_ref()
            .edges()
            .enumerate()
            .map(|(i, e)| (e.e, i))
            .collect();
        for (i, e) in later.edges().enumerate() {
            let at = index.get(&e.e).copied();
            self.put_edge(at, e, &later.edge_means[i * d_e..(i + 1) * d_e]);
        }
    }
}

/// Every merged node's delta, in two shared arrays: per delta a header
/// `[vertices, slots, edges, means_at, owner]` and its records in `ints`, its vertex means
/// then edge means in `means` from `means_at`. A delta that is replaced or released leaves
/// a hole (its owner set to `DEAD`), and once holes are a quarter of the pool the live
/// deltas slide down in place, in pool order: no second buffer and no sort.
#[derive(Debug, Clone, Default)]
pub(super) struct Pool {
    ints: Vec<u32>,
    means: Vec<f64>,
    dead_ints: usize,
    dead_means: usize,
}

/// The owner of a released delta.
const DEAD: u32 = u32::MAX;

impl Pool {
    /// Store `d` for node index `owner` (given later by [`Pool::set_owner`] when `None`);
    /// entries must have `d_v` (vertex) and `d_e` (edge) means each.
    pub(super) fn store(&mut self, d: &DeltaRef<'_>, owner: Option<usize>) -> Pooled {
        let counts = [
            d.vertices.len() / VERTEX,
            d.slots.len() / SLOT,
            d.edges.len() / EDGE,
        ];
        let at = self.push_header(counts, owner.map_or(DEAD, |i| i as u32));
        extend_short(&mut self.ints, d.vertices);
        extend_short(&mut self.ints, d.slots);
        extend_short(&mut self.ints, d.edges);
        extend_short(&mut self.means, d.vertex_means);
        extend_short(&mut self.means, d.edge_means);
        at
    }

    /// Fold the fresh change `later` (written on top of the delta at `p`) into that delta,
    /// for node index `owner`: the entries [`Fresh::append_to`] would leave in a copy. A
    /// move onto a vertex and an edge the delta holds is written in place; anything else
    /// copies the delta to the end of the pool with the new entries, leaving a hole.
    pub(super) fn fold_fresh(
        &mut self,
        p: Pooled,
        later: &Fresh<'_>,
        (d_e, d_v): (usize, usize),
        owner: usize,
    ) -> Pooled {
        let at = p.0 as usize;
        let h = &self.ints[at..at + HEADER];
        let (nv, ns, ne, m) = (h[0] as usize, h[1] as usize, h[2] as usize, h[3] as usize);
        let v0 = at + HEADER;
        let s0 = v0 + nv * VERTEX;
        let e0 = s0 + ns * SLOT;
        let end = e0 + ne * EDGE;
        let (e, slots) = later.edge_and_slots();
        let v = later.vertex_entry();
        // As in `append_to`: only a revisit looks for its entries.
        let vi = (v.degree == 0)
            .then(|| {
                self.ints[v0..s0]
                    .chunks_exact(VERTEX)
                    .position(|r| r[0] == v.x)
            })
            .flatten();
        let ei = (e.from_slot == UNEXPLORED)
            .then(|| {
                self.ints[e0..end]
                    .chunks_exact(EDGE)
                    .position(|r| r[0] == e.e)
            })
            .flatten();
        let me = m + nv * d_v;
        if let (None, Some(i), Some(j)) = (slots, vi, ei) {
            self.ints[v0 + i * VERTEX + 3] = v.count;
            copy_short(&mut self.means[m + i * d_v..m + (i + 1) * d_v], later.vm);
            self.ints[e0 + j * EDGE + 1] = e.count;
            copy_short(&mut self.means[me + j * d_e..me + (j + 1) * d_e], later.em);
            self.ints[at + 4] = owner as u32;
            return p;
        }
        let counts = [
            nv + usize::from(vi.is_none()),
            ns + slots.map_or(0, |s| s.len()),
            ne + usize::from(ei.is_none()),
        ];
        let new_at = self.push_header(counts, owner as u32);
        let w = self.ints.len();
        self.ints.extend_from_within(v0..s0);
        match vi {
            Some(i) => self.ints[w + i * VERTEX + 3] = v.count,
            None => self
                .ints
                .extend_from_slice(&[v.x, v.degree, v.offset, v.count]),
        }
        self.ints.extend_from_within(s0..e0);
        for s in slots.iter().flatten() {
            self.ints.extend_from_slice(&[s.s, s.twin, s.edge]);
        }
        let w = self.ints.len();
        self.ints.extend_from_within(e0..end);
        match ei {
            Some(j) => self.ints[w + j * EDGE + 1] = e.count,
            None => self.ints.extend_from_slice(&[e.e, e.count, e.from_slot]),
        }
        let w = self.means.len();
        self.means.extend_from_within(m..me);
        match vi {
            Some(i) => copy_short(&mut self.means[w + i * d_v..w + (i + 1) * d_v], later.vm),
            None => extend_short(&mut self.means, later.vm),
        }
        let w = self.means.len();
        self.means.extend_from_within(me..me + ne * d_e);
        match ei {
            Some(j) => copy_short(&mut self.means[w + j * d_e..w + (j + 1) * d_e], later.em),
            None => extend_short(&mut self.means, later.em),
        }
        self.release(p, d_e, d_v);
        new_at
    }

    /// Store the fresh change `later` written on top of the fresh change `first`, for node
    /// index `owner`: the entries left by appending both to an empty delta
    /// ([`Fresh::append_to`]), without building that delta.
    pub(super) fn store_fresh_pair(
        &mut self,
        first: &Fresh<'_>,
        later: &Fresh<'_>,
        owner: usize,
    ) -> Pooled {
        let (v0, v1) = (first.vertex_entry(), later.vertex_entry());
        let ((e0, s0), (e1, s1)) = (first.edge_and_slots(), later.edge_and_slots());
        // As in `append_to`: only a revisit looks for its entries, and `first` has one each.
        let one_vertex = v1.degree == 0 && v1.x == v0.x;
        let one_edge = e1.from_slot == UNEXPLORED && e1.e == e0.e;
        let slots = || s0.iter().chain(&s1).flatten();
        let counts = [
            2 - usize::from(one_vertex),
            slots().count(),
            2 - usize::from(one_edge),
        ];
        let at = self.push_header(counts, owner as u32);
        if one_vertex {
            self.ints
                .extend_from_slice(&[v0.x, v0.degree, v0.offset, v1.count]);
        } else {
            self.ints.extend_from_slice(&[
                v0.x, v0.degree, v0.offset, v0.count, v1.x, v1.degree, v1.offset, v1.count,
            ]);
        }
        for s in slots() {
            self.ints.extend_from_slice(&[s.s, s.twin, s.edge]);
        }
        if one_edge {
            self.ints.extend_from_slice(&[e0.e, e1.count, e0.from_slot]);
        } else {
            self.ints.extend_from_slice(&[
                e0.e,
                e0.count,
                e0.from_slot,
                e1.e,
                e1.count,
                e1.from_slot,
            ]);
        }
        if !one_vertex {
            extend_short(&mut self.means, first.vm);
        }
        extend_short(&mut self.means, later.vm);
        if !one_edge {
            extend_short(&mut self.means, first.em);
        }
        extend_short(&mut self.means, later.em);
        at
    }

    /// Start a delta at the end of the pool: its header, for `counts` records of vertices,
    /// slots and edges, and means that follow at the end of `means`.
    fn push_header(&mut self, counts: [usize; 3], owner: u32) -> Pooled {
        let at = u32::try_from(self.ints.len()).expect("more than 2^32 pooled entries");
        let means_at = u32::try_from(self.means.len()).expect("more than 2^32 pooled means");
        self.ints.extend(counts.map(|c| c as u32));
        self.ints.extend_from_slice(&[means_at, owner]);
        Pooled(at)
    }

    /// The sizes of the delta at `at`: ints (with its header) and means.
    fn sizes(&self, at: usize, d_e: usize, d_v: usize) -> (usize, usize) {
        let h = &self.ints[at..at + HEADER];
        let (nv, ns, ne) = (h[0] as usize, h[1] as usize, h[2] as usize);
        (
            HEADER + nv * VERTEX + ns * SLOT + ne * EDGE,
            nv * d_v + ne * d_e,
        )
    }

    #[inline]
    pub(super) fn get(&self, p: Pooled, d_e: usize, d_v: usize) -> DeltaRef<'_> {
        let at = p.0 as usize;
        let h = &self.ints[at..at + HEADER];
        let (nv, ns, ne) = (h[0] as usize, h[1] as usize, h[2] as usize);
        let m = h[3] as usize;
        let v = at + HEADER;
        let s = v + nv * VERTEX;
        let e = s + ns * SLOT;
        let me = m + nv * d_v;
        DeltaRef {
            vertices: &self.ints[v..s],
            slots: &self.ints[s..e],
            edges: &self.ints[e..e + ne * EDGE],
            vertex_means: &self.means[m..me],
            edge_means: &self.means[me..me + ne * d_e],
        }
    }

    pub(super) fn set_owner(&mut self, p: Pooled, owner: usize) {
        self.ints[p.0 as usize + 4] = owner as u32;
    }

    /// The delta at `p` is no longer used.
    pub(super) fn release(&mut self, p: Pooled, d_e: usize, d_v: usize) {
        let (ints, means) = self.sizes(p.0 as usize, d_e, d_v);
        self.ints[p.0 as usize + 4] = DEAD;
        self.dead_ints += ints;
        self.dead_means += means;
    }

    /// Slide the live deltas down over the holes once they are a quarter of the pool,
    /// telling `moved` each live delta's owner and new place. Copying the live deltas
    /// costs little next to the step whose folds left the holes.
    pub(super) fn compact(&mut self, d_e: usize, d_v: usize, mut moved: impl FnMut(u32, Pooled)) {
        if self.dead_ints * 4 <= self.ints.len() {
            return;
        }
        let (mut read, mut write, mut write_means) = (0, 0, 0);
        while read < self.ints.len() {
            let (ints, means) = self.sizes(read, d_e, d_v);
            let owner = self.ints[read + 4];
            if owner != DEAD {
                let from = self.ints[read + 3] as usize;
                self.ints.copy_within(read..read + ints, write);
                self.means.copy_within(from..from + means, write_means);
                self.ints[write + 3] = write_means as u32;
                moved(owner, Pooled(write as u32));
                write += ints;
                write_means += means;
            }
            read += ints;
        }
        self.ints.truncate(write);
        self.means.truncate(write_means);
        (self.dead_ints, self.dead_means) = (0, 0);
    }

    /// Give back spare room (see [`shrink_slack`]).
    pub(super) fn shrink(&mut self) {
        shrink_slack(&mut self.ints);
        shrink_slack(&mut self.means);
    }

    /// Bytes of the live deltas.
    pub(super) fn live_bytes(&self) -> usize {
        (self.ints.len() - self.dead_ints) * 4 + (self.means.len() - self.dead_means) * 8
    }

    /// Bytes allocated.
    pub(super) fn allocated_bytes(&self) -> usize {
        self.ints.capacity() * 4 + self.means.capacity() * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::Extent;

    fn node(vertex: u32, extent: Extent, change: Change) -> Node {
        Node::new(None, vertex, 0, extent, (0.0, 0.0), change)
    }

    /// Vertex, slot and edge records.
    type Records = (Vec<[u32; 4]>, Vec<[u32; 3]>, Vec<[u32; 3]>);

    fn entries(d: &DeltaRef<'_>) -> Records {
        (
            d.vertices()
                .map(|v| [v.x, v.degree, v.offset, v.count])
                .collect(),
            d.slots().map(|s| [s.s, s.twin, s.edge]).collect(),
            d.edges().map(|e| [e.e, e.count, e.from_slot]).collect(),
        )
    }

    /// A fresh change read in place answers every lookup as the entries it stands for
    /// (written out by hand here) do.
    #[test]
    fn a_fresh_change_reads_as_its_entries() {
        let extent = Extent {
            vertices: 3,
            edges: 4,
            slots: 9,
        };
        let (em, vm) = ([0.5], [1.5]);
        let cases = [
            (
                Change::Move {
                    edge: 1,
                    edge_count: 3,
                    vertex_count: 4,
                },
                (vec![[2, 0, 0, 4]], vec![], vec![[1, 3, UNEXPLORED]]),
            ),
            (
                Change::NewVertex { slot: 2, degree: 3 },
                (
                    vec![[2, 3, 6, 1]],
                    vec![[2, 6, 3], [6, 2, 3]],
                    vec![[3, 1, 2]],
                ),
            ),
            (
                Change::Closure {
                    slot: 1,
                    twin: 5,
                    vertex_count: 2,
                },
                (
                    vec![[2, 0, 0, 2]],
                    vec![[1, 5, 3], [5, 1, 3]],
                    vec![[3, 1, 1]],
                ),
            ),
        ];
        for (change, expected) in cases {
            let n = node(2, extent, change);
            let fresh = Fresh::new(&n, &em, &vm);
            let mut d = Delta::default();
            fresh.append_to(&mut d);
            let d = d.as_ref();
            assert_eq!(entries(&d), expected);
            for key in 0..12 {
                let same_vertex = match (fresh.vertex(key), d.vertex(key, 1)) {
                    (Some((a, am)), Some((b, bm))) => {
                        (a.x, a.degree, a.offset, a.count, am)
                            == (b.x, b.degree, b.offset, b.count, bm)
                    }
                    (a, b) => a.is_none() && b.is_none(),
                };
                assert!(same_vertex, "vertex {key}");
                assert_eq!(fresh.edge(key), d.edge(key, 1), "edge {key}");
                assert_eq!(fresh.slot(key), d.slot(key), "slot {key}");
                assert_eq!(fresh.created_owner(key), d.created_owner(key));
            }
        }
    }

    /// Folding a fresh change into a pooled delta leaves the entries a copy with the change
    /// appended holds: in place for a move onto entries the delta has, else in a copy at
    /// the end of the pool, the old place released.
    #[test]
    fn a_fresh_change_folds_into_a_pooled_delta_as_into_a_copy() {
        let extent = Extent {
            vertices: 4,
            edges: 4,
            slots: 12,
        };
        let mut base = Delta::default();
        for (x, count) in [(1, 2), (2, 5)] {
            base.push_vertex(VertexEntry {
                x,
                degree: 0,
                offset: 0,
                count,
            });
        }
        base.push_slot(SlotEntry {
            s: 0,
            twin: 4,
            edge: 0,
        });
        base.push_edge(EdgeEntry {
            e: 1,
            count: 3,
            from_slot: UNEXPLORED,
        });
        base.set_means(vec![0.25, 0.5], vec![0.75, -1.0]);
        let (em, vm) = ([2.5, -2.0], [9.0]);
        let moved = |edge, vertex| {
            let change = Change::Move {
                edge,
                edge_count: 4,
                vertex_count: 6,
            };
            (node(vertex, extent, change), vertex == 2 && edge == 1)
        };
        let cases = [
            moved(1, 2),
            moved(2, 2),
            moved(1, 3),
            (
                node(3, extent, Change::NewVertex { slot: 5, degree: 3 }),
                false,
            ),
            (
                node(
                    1,
                    extent,
                    Change::Closure {
                        slot: 6,
                        twin: 7,
                        vertex_count: 3,
                    },
                ),
                false,
            ),
        ];
        for (n, in_place) in cases {
            let fresh = Fresh::new(&n, &em, &vm);
            let mut want = Delta::default();
            want.copy_from(&base.as_ref());
            fresh.append_to(&mut want);
            let mut pool = Pool::default();
            let p = pool.store(&base.as_ref(), Some(0));
            let q = pool.fold_fresh(p, &fresh, (2, 1), 7);
            assert_eq!(q.0 == p.0, in_place, "{:?}", n.change);
            let got = pool.get(q, 2, 1);
            assert_eq!(entries(&got), entries(&want.as_ref()));
            assert_eq!(got.vertex_means(), want.vertex_means.as_slice());
            assert_eq!(got.edge_means(), want.edge_means.as_slice());
            assert_eq!(pool.ints[q.0 as usize + 4], 7, "the owner");
            assert_eq!(pool.live_bytes(), {
                let mut only = Pool::default();
                only.store(&want.as_ref(), None);
                only.live_bytes()
            });
        }
    }

    /// Two fresh changes stored as one leave the entries both appended to an empty delta
    /// hold: one entry for a vertex or edge the later one revisits, two otherwise.
    #[test]
    fn two_fresh_changes_store_as_their_fold() {
        let extent = |vertices, edges| Extent {
            vertices,
            edges,
            slots: 3 * vertices,
        };
        let moved = |vertex, edge, (vertices, edges)| {
            let change = Change::Move {
                edge,
                edge_count: 4,
                vertex_count: 6,
            };
            node(vertex, extent(vertices, edges), change)
        };
        let new_vertex = |(vertices, edges)| {
            let change = Change::NewVertex { slot: 5, degree: 3 };
            node(vertices - 1, extent(vertices, edges), change)
        };
        let closure = |vertex, (vertices, edges)| {
            let change = Change::Closure {
                slot: 1,
                twin: 7,
                vertex_count: 3,
            };
            node(vertex, extent(vertices, edges), change)
        };
        // (first, later, vertex and edge entries of the fold)
        let pairs = [
            (moved(2, 1, (4, 4)), moved(2, 1, (4, 4)), (1, 1)),
            (moved(2, 1, (4, 4)), moved(3, 1, (4, 4)), (2, 1)),
            (moved(2, 1, (4, 4)), moved(2, 0, (4, 4)), (1, 2)),
            (moved(2, 1, (4, 4)), closure(2, (4, 5)), (1, 2)),
            (moved(2, 1, (4, 4)), new_vertex((5, 5)), (2, 2)),
            (new_vertex((5, 5)), moved(4, 4, (5, 5)), (1, 1)),
            (new_vertex((5, 5)), closure(1, (5, 6)), (2, 2)),
            (new_vertex((5, 5)), new_vertex((6, 6)), (2, 2)),
            (closure(3, (4, 5)), moved(0, 4, (4, 5)), (2, 1)),
        ];
        let (em, vm) = ([2.5, -2.0], [9.0]);
        let (later_em, later_vm) = ([0.5, 1.0], [-3.0]);
        for (first, later, (vertices, edges)) in &pairs {
            let first = Fresh::new(first, &em, &vm);
            let later = Fresh::new(later, &later_em, &later_vm);
            let mut want = Delta::default();
            first.append_to(&mut want);
            later.append_to(&mut want);
            // A delta before it, so that the pair starts past the pool's first records.
            let mut pool = Pool::default();
            pool.store(&want.as_ref(), Some(0));
            let p = pool.store_fresh_pair(&first, &later, 7);
            let got = pool.get(p, 2, 1);
            assert_eq!(entries(&got), entries(&want.as_ref()));
            assert_eq!(
                (got.vertices().count(), got.edges().count()),
                (*vertices, *edges)
            );
            assert_eq!(got.vertex_means(), want.vertex_means.as_slice());
            assert_eq!(got.edge_means(), want.edge_means.as_slice());
            assert_eq!(pool.ints[p.0 as usize + 4], 7, "the owner");
        }
    }

    /// Compaction slides the live deltas over the holes and keeps every one intact.
    #[test]
    fn compaction_keeps_the_live_deltas() {
        let delta = |x: u32, n: usize| {
            let mut d = Delta::default();
            for i in 0..n as u32 {
                d.push_vertex(VertexEntry {
                    x: x + i,
                    degree: 0,
                    offset: 0,
                    count: 1 + i,
                });
                d.push_edge(EdgeEntry {
                    e: x + i,
                    count: 2,
                    from_slot: UNEXPLORED,
                });
            }
            let vm = (0..n).map(|i| f64::from(x) + i as f64).collect();
            let em = (0..2 * n).map(|i| -(i as f64)).collect();
            d.set_means(vm, em);
            d
        };
        let ds = [delta(10, 2), delta(20, 9), delta(30, 1)];
        let mut pool = Pool::default();
        let at: Vec<Pooled> = ds
            .iter()
            .enumerate()
            .map(|(i, d)| pool.store(&d.as_ref(), Some(i)))
            .collect();
        pool.release(at[1], 2, 1);
        let mut moved = Vec::new();
        pool.compact(2, 1, |owner, p| moved.push((owner, p)));
        assert_eq!(moved.iter().map(|m| m.0).collect::<Vec<_>>(), [0, 2]);
        for (owner, p) in moved {
            let (got, want) = (pool.get(p, 2, 1), ds[owner as usize].as_ref());
            assert_eq!(entries(&got), entries(&want));
            assert_eq!(got.vertex_means(), want.vertex_means());
            assert_eq!(got.edge_means(), want.edge_means());
        }
        assert_eq!(pool.live_bytes(), (2 * 5 + 3 * 7) * 4 + (3 + 6) * 8);
    }
}
