//! What a node changed in the map, as absolute values: a fresh node's [`Change`] (one move,
//! new vertex or closure) and the [`Delta`] a folded node holds, with how deltas are
//! folded into one another and written into a working map.

use std::collections::HashMap;

use super::Node;
use crate::map::{copy_short, Map, UNEXPLORED};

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
    pub(super) fn clear(&mut self) {
        self.vertices.clear();
        self.vertex_means.clear();
        self.slots.clear();
        self.edges.clear();
        self.edge_means.clear();
    }

    pub(super) fn len(&self) -> usize {
        self.vertices.len() + self.slots.len() + self.edges.len()
    }

    pub(super) fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.vertices.capacity() * size_of::<VertexEntry>()
            + self.slots.capacity() * size_of::<SlotEntry>()
            + self.edges.capacity() * size_of::<EdgeEntry>()
            + (self.vertex_means.capacity() + self.edge_means.capacity()) * 8
    }

    pub(super) fn live_bytes(&self) -> usize {
        use std::mem::size_of;
        self.vertices.len() * size_of::<VertexEntry>()
            + self.slots.len() * size_of::<SlotEntry>()
            + self.edges.len() * size_of::<EdgeEntry>()
            + (self.vertex_means.len() + self.edge_means.len()) * 8
    }

    #[inline]
    pub(super) fn find_vertex(&self, x: u32) -> Option<usize> {
        self.vertices.iter().position(|v| v.x == x)
    }

    #[inline]
    pub(super) fn find_edge(&self, e: u32) -> Option<usize> {
        self.edges.iter().position(|v| v.e == e)
    }

    #[inline]
    pub(super) fn find_slot(&self, s: u32) -> Option<&SlotEntry> {
        self.slots.iter().find(|v| v.s == s)
    }

    /// Write a vertex entry at index `at` (an existing entry for the key, whose structure a
    /// statistics-only entry keeps) or append it.
    pub(super) fn put_vertex(&mut self, at: Option<usize>, v: VertexEntry, mean: &[f64]) {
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

    pub(super) fn put_edge(&mut self, at: Option<usize>, e: EdgeEntry, mean: &[f64]) {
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
    pub(super) fn absorb(&mut self, later: &Delta, d_e: usize, d_v: usize) {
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
    pub(super) fn apply(&self, map: &mut Map, d_e: usize, d_v: usize) {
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

/// The changes of a fresh node as absolute entries, appended to `out`.
pub(super) fn entries_of(node: &Node, em: &[f64], vm: &[f64], out: &mut Delta) {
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
