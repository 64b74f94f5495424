//! Walking the tree: a [`Cursor`] holds a working map and walks the tree in leaf order
//! (depth-first order, MODEL.md section 6), applying the changes of ancestors on the way
//! down and undoing them on the way up, so one pass over all leaves costs the size of the
//! live tree. A leaf itself is not applied: its changes are an overlay that lookups consult
//! first ([`View`]), and only a leaf whose expansion needs its whole map (an unexplored
//! departure) is written in. Cursors only read the tree, so several walk it at once, one
//! per thread.

use super::delta::{DeltaRef, Entries};
use super::{NodeId, Tree};
use crate::map::{Map, Mark, UNEXPLORED};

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

/// A node's map without writing it: its own entries over the working map positioned at
/// its parent. Lookups scan the (short) entries first.
pub(crate) struct View<'a> {
    map: &'a Map,
    over: Entries<'a>,
    d_e: usize,
    d_v: usize,
}

impl<'a> View<'a> {
    #[inline]
    pub fn vertex(&self, x: u32) -> VertexRef<'a> {
        match self.over.vertex(x, self.d_v) {
            Some((v, mean)) => {
                let (degree, offset) = if v.degree == 0 {
                    (self.map.degree(x), self.map.offset(x))
                } else {
                    (v.degree, v.offset)
                };
                VertexRef {
                    degree,
                    offset,
                    count: v.count,
                    mean,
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
        match self.over.edge(e, self.d_e) {
            Some((count, mean)) => EdgeRef { count, mean },
            None => EdgeRef {
                count: self.map.edge_count(e),
                mean: self.map.edge_mean(e),
            },
        }
    }

    /// `(twin, edge)` of global slot `s`, `UNEXPLORED` for both when unexplored.
    #[inline]
    pub fn slot(&self, s: u32) -> (u32, u32) {
        match self.over.slot(s) {
            Some(found) => found,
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
            .created_owner(s)
            .expect("a slot beyond the map belongs to a vertex the delta created")
    }
}

struct Frame {
    node: NodeId,
    label: u32,
    mark: Mark,
}

/// A working map and the position in the tree it holds. Reads the tree only, so one per
/// thread can walk it at once.
pub(crate) struct Cursor {
    map: Map,
    /// The nodes applied, a path down from the root: labels grow up the stack.
    stack: Vec<Frame>,
    path: Vec<NodeId>,
}

impl Cursor {
    /// A cursor at no node, for `tree` as it is now (its nodes must not change while the
    /// cursor is used).
    pub fn new(tree: &Tree) -> Self {
        Cursor {
            map: Map::new(tree.d_e, tree.d_v),
            stack: Vec::new(),
            path: Vec::new(),
        }
    }

    /// Forget the position, keeping the buffers.
    pub fn reset(&mut self) {
        self.map.clear();
        self.stack.clear();
    }

    /// Bytes the cursor holds on the heap.
    pub fn heap_bytes(&self) -> usize {
        use crate::arena::heap_bytes;
        self.map.heap_bytes() + heap_bytes(&self.stack) + heap_bytes(&self.path)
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
        // Frames at `base` and above are no ancestors of `n`: labels grow down every path,
        // so a frame labelled above `n` is not one, and below those the top frame is `n`
        // itself or every frame is labelled below it.
        let mut base = self.stack.len();
        loop {
            let node = &tree.nodes[n];
            while base > 0 && self.stack[base - 1].label > node.label {
                base -= 1;
            }
            if base > 0 && self.stack[base - 1].node == n {
                break;
            }
            self.path.push(n);
            match node.parent {
                Some(p) => n = p,
                None => break,
            }
        }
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
    pub fn view<'a>(&'a self, tree: &'a Tree, leaf: NodeId) -> View<'a> {
        View {
            map: &self.map,
            over: tree.entries(leaf),
            d_e: tree.d_e,
            d_v: tree.d_v,
        }
    }

    /// The map as it is, as a view (after [`Cursor::apply_leaf`]).
    pub fn plain_view(&self) -> View<'_> {
        View {
            map: &self.map,
            over: Entries::Pooled(DeltaRef::default()),
            d_e: self.map.d_e(),
            d_v: self.map.d_v(),
        }
    }

    /// Apply a node in a frame of its own.
    fn push(&mut self, tree: &Tree, id: NodeId) {
        self.stack.push(Frame {
            node: id,
            label: tree.nodes[id].label,
            mark: self.map.mark(),
        });
        tree.entries(id).apply(&mut self.map, tree.d_e, tree.d_v);
        assert_eq!(
            self.map.extent(),
            tree.nodes[id].extent,
            "a node's map has another size than it records"
        );
    }
}
