//! The edge-ordered map (rotation system) of MODEL.md section 1, with its measurement
//! statistics, as one mutable *working map* that the tree traversal moves between
//! hypotheses: a node's changes are written with an undo log and taken back on the way up.
//! Only elements that existed at the last mark are logged: what a node creates is taken
//! back by restoring the map's sizes.
//!
//! The map keeps an index of the vertices with unexplored slots, by degree
//! ([`Map::open_vertices`]), so that enumerating loop closures costs the open vertices of
//! the measured degree rather than every place closed already.
//!
//! Slots are numbered globally: vertex `x` owns slots `offset(x) .. offset(x) + degree(x)`,
//! local slot `j` being global slot `offset(x) + j`.

/// Marks an unexplored slot.
pub const UNEXPLORED: u32 = u32::MAX;
#[derive(Clone, Copy, Debug)]
enum Undo {
    Vertex {
        x: u32,
        count: u32,
    },
    /// An existing edge's first slot never changes: only its statistics are logged.
    Edge {
        e: u32,
        count: u32,
    },
    Slot {
        s: u32,
        twin: u32,
        edge: u32,
    },
}

/// Sizes of the map, restored as a whole when a node is taken back.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct Extent {
    pub vertices: u32,
    pub edges: u32,
    pub slots: u32,
}

/// A mark in the undo log: taking the map back to it restores everything written since.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Mark {
    extent: Extent,
    undo: usize,
    undo_means: usize,
}

#[derive(Clone, Debug)]
pub struct Map {
    d_e: usize,
    d_v: usize,
    extent: Extent,
    /// The sizes at the last mark or rewind: an element at or beyond them was created
    /// since, after every mark still to be rewound to, so writing it needs no undo entry.
    base: Extent,
    // A record per vertex, slot and edge: what one lookup or write needs, in one place
    // (the means stay in flat arrays of `d_v` and `d_e` per element).
    vertices: Vec<VertexRec>,
    vmean: Vec<f64>,
    slots: Vec<SlotRec>,
    edges: Vec<EdgeRec>,
    emean: Vec<f64>,
    // undo log
    undo: Vec<Undo>,
    undo_means: Vec<f64>,
    open: OpenIndex,
}

#[derive(Clone, Copy, Debug, Default)]
struct VertexRec {
    degree: u32,
    offset: u32,
    count: u32,
}

#[derive(Clone, Copy, Debug)]
struct SlotRec {
    twin: u32,
    edge: u32,
    owner: u32,
}

#[derive(Clone, Copy, Debug, Default)]
struct EdgeRec {
    count: u32,
    from_slot: u32,
}

/// Which vertices have unexplored slots and which have each degree, as bitsets over vertex
/// ids, kept up to date by every slot write (logged or not, and undone). Bits of vertices
/// beyond the map's extent are stale: iteration masks them and creating a vertex resets
/// its own.
#[derive(Clone, Debug, Default)]
struct OpenIndex {
    /// Per vertex, its unexplored slots.
    unexplored: Vec<u32>,
    /// Bit `x`: vertex `x` has an unexplored slot.
    open: Vec<u64>,
    /// Indexed by degree, bit `x`: vertex `x` has that degree (missing words are 0). Indexed
    /// rather than searched: creating a vertex, the commonest write of a cursor, looks its
    /// degree's set up. The table is as long as the largest degree met (24 B a degree).
    by_degree: Vec<Vec<u64>>,
}

impl OpenIndex {
    fn heap_bytes(&self) -> usize {
        use crate::arena::heap_bytes;
        heap_bytes(&self.unexplored)
            + heap_bytes(&self.open)
            + heap_bytes(&self.by_degree)
            + self.by_degree.iter().map(heap_bytes).sum::<usize>()
    }

    fn degree_bits(&self, degree: u32) -> Option<&[u64]> {
        self.by_degree
            .get(degree as usize)
            .filter(|b| !b.is_empty())
            .map(|b| &b[..])
    }

    /// Vertex `x`, formerly of degree `old` (`None`: never made), is made with `degree`
    /// slots, all unexplored.
    #[inline]
    fn create(&mut self, x: u32, old: Option<u32>, degree: u32) {
        let xi = x as usize;
        if self.unexplored.len() <= xi {
            self.unexplored.resize(xi + 1, 0);
            self.open.resize(xi / 64 + 1, 0);
        }
        // Made again with its old degree (a sibling's), as most vertices are: its degree
        // bit is set already.
        if old != Some(degree) {
            self.set_degree(x, old, degree);
        }
        self.unexplored[xi] = degree;
        self.set_open(x, degree > 0);
    }

    /// Move vertex `x`'s bit from degree `old`'s bitset to `degree`'s.
    fn set_degree(&mut self, x: u32, old: Option<u32>, degree: u32) {
        let (w, bit) = (x as usize / 64, 1u64 << (x % 64));
        if let Some(word) = old.and_then(|d| self.by_degree.get_mut(d as usize)?.get_mut(w)) {
            *word &= !bit;
        }
        let d = degree as usize;
        if self.by_degree.len() <= d {
            self.by_degree.resize_with(d + 1, Vec::new);
        }
        let b = &mut self.by_degree[d];
        if b.len() <= w {
            b.resize(w + 1, 0);
        }
        b[w] |= bit;
    }

    /// A slot of vertex `x` was explored (`true`) or made unexplored again (`false`).
    #[inline(always)]
    fn explored(&mut self, x: u32, explored: bool) {
        let n = &mut self.unexplored[x as usize];
        if explored {
            *n -= 1;
        } else {
            *n += 1;
        }
        let open = *n > 0;
        self.set_open(x, open);
    }

    #[inline(always)]
    fn set_open(&mut self, x: u32, open: bool) {
        let (word, bit) = (&mut self.open[x as usize / 64], 1u64 << (x % 64));
        if open {
            *word |= bit;
        } else {
            *word &= !bit;
        }
    }
}

/// The vertices below `end` set in `open` (and in `degree` when given), in increasing order.
pub(crate) struct OpenVertices<'a> {
    open: &'a [u64],
    degree: Option<&'a [u64]>,
    end: u32,
    /// The next word to load, and the bits of the current one not yet yielded.
    word: usize,
    bits: u64,
}

impl OpenVertices<'_> {
    /// Word `w` of the set, without the bits at or beyond `end`.
    #[inline]
    fn load(&self, w: usize) -> u64 {
        let mut bits = self.open[w];
        if let Some(d) = self.degree {
            bits &= d.get(w).copied().unwrap_or(0);
        }
        let first = w as u64 * 64;
        let end = u64::from(self.end);
        if end < first + 64 {
            bits &= (1u64 << (end - first)) - 1;
        }
        bits
    }
}

impl Iterator for OpenVertices<'_> {
    type Item = u32;

    #[inline]
    fn next(&mut self) -> Option<u32> {
        while self.bits == 0 {
            if self.word as u64 * 64 >= u64::from(self.end) {
                return None;
            }
            self.bits = self.load(self.word);
            self.word += 1;
        }
        let x = (self.word - 1) as u32 * 64 + self.bits.trailing_zeros();
        self.bits &= self.bits - 1;
        Some(x)
    }
}

impl Map {
    pub fn new(d_e: usize, d_v: usize) -> Self {
        Map {
            d_e,
            d_v,
            extent: Extent::default(),
            base: Extent::default(),
            vertices: Vec::new(),
            vmean: Vec::new(),
            slots: Vec::new(),
            edges: Vec::new(),
            emean: Vec::new(),
            undo: Vec::new(),
            undo_means: Vec::new(),
            open: OpenIndex::default(),
        }
    }

    /// Bytes the map holds on the heap.
    pub(crate) fn heap_bytes(&self) -> usize {
        use crate::arena::heap_bytes;
        heap_bytes(&self.vertices)
            + heap_bytes(&self.slots)
            + heap_bytes(&self.edges)
            + heap_bytes(&self.vmean)
            + heap_bytes(&self.emean)
            + heap_bytes(&self.undo)
            + heap_bytes(&self.undo_means)
            + self.open.heap_bytes()
    }

    /// Forget everything (keeps the allocations).
    pub(crate) fn clear(&mut self) {
        self.extent = Extent::default();
        self.base = Extent::default();
        self.undo.clear();
        self.undo_means.clear();
    }

    pub(crate) fn d_e(&self) -> usize {
        self.d_e
    }
    pub(crate) fn d_v(&self) -> usize {
        self.d_v
    }
    pub fn num_vertices(&self) -> u32 {
        self.extent.vertices
    }
    pub fn num_edges(&self) -> u32 {
        self.extent.edges
    }
    pub fn num_slots(&self) -> u32 {
        self.extent.slots
    }
    pub(crate) fn extent(&self) -> Extent {
        self.extent
    }
    /// Unexplored slots in the whole map: every edge explores exactly two slots.
    pub fn num_unexplored(&self) -> u32 {
        self.extent.slots - 2 * self.extent.edges
    }
    /// Unexplored slots of vertex `x`, from the open index (no scan of its slots).
    #[inline]
    pub(crate) fn unexplored_at(&self, x: u32) -> u32 {
        self.open.unexplored[x as usize]
    }
    #[inline]
    pub fn degree(&self, x: u32) -> u32 {
        self.vertices[x as usize].degree
    }
    #[inline]
    pub fn offset(&self, x: u32) -> u32 {
        self.vertices[x as usize].offset
    }
    /// Twin (global slot) of global slot `s`, or `UNEXPLORED`.
    #[inline]
    pub fn twin(&self, s: u32) -> u32 {
        self.slots[s as usize].twin
    }
    #[inline]
    pub fn slot_edge(&self, s: u32) -> u32 {
        self.slots[s as usize].edge
    }
    /// Vertex that owns global slot `s`.
    #[inline]
    pub fn owner(&self, s: u32) -> u32 {
        self.slots[s as usize].owner
    }
    #[inline]
    pub fn vertex_count(&self, x: u32) -> u32 {
        self.vertices[x as usize].count
    }
    #[inline]
    pub fn vertex_mean(&self, x: u32) -> &[f64] {
        let d = self.d_v;
        &self.vmean[x as usize * d..(x as usize + 1) * d]
    }
    #[inline]
    pub fn edge_count(&self, e: u32) -> u32 {
        self.edges[e as usize].count
    }
    #[inline]
    pub fn edge_mean(&self, e: u32) -> &[f64] {
        let d = self.d_e;
        &self.emean[e as usize * d..(e as usize + 1) * d]
    }
    /// The slot the edge was first departed by when it was created.
    #[inline]
    pub fn edge_from_slot(&self, e: u32) -> u32 {
        self.edges[e as usize].from_slot
    }

    pub(crate) fn mark(&mut self) -> Mark {
        self.base = self.extent;
        Mark {
            extent: self.extent,
            undo: self.undo.len(),
            undo_means: self.undo_means.len(),
        }
    }

    /// Take back everything written since `mark`, newest first.
    pub(crate) fn rewind(&mut self, mark: Mark) {
        while self.undo.len() > mark.undo {
            match self.undo.pop().expect("undo log is longer than the mark") {
                Undo::Vertex { x, count } => {
                    let (d, xi) = (self.d_v, x as usize);
                    let n = self.undo_means.len() - d;
                    copy_short(&mut self.vmean[xi * d..(xi + 1) * d], &self.undo_means[n..]);
                    self.undo_means.truncate(n);
                    self.vertices[xi].count = count;
                }
                Undo::Edge { e, count } => {
                    let (d, ei) = (self.d_e, e as usize);
                    let n = self.undo_means.len() - d;
                    copy_short(&mut self.emean[ei * d..(ei + 1) * d], &self.undo_means[n..]);
                    self.undo_means.truncate(n);
                    self.edges[ei].count = count;
                }
                Undo::Slot { s, twin, edge } => self.write_slot(s, twin, edge),
            }
        }
        debug_assert_eq!(self.undo_means.len(), mark.undo_means);
        self.extent = mark.extent;
        self.base = mark.extent;
    }

    /// Append vertex `x == num_vertices()` with `degree` unexplored slots.
    #[inline(always)]
    pub(crate) fn push_vertex(&mut self, x: u32, degree: u32) {
        debug_assert_eq!(x, self.extent.vertices);
        let (xi, off) = (x as usize, self.extent.slots);
        let old = self.vertices.get(xi).map(|v| v.degree);
        if old.is_none() {
            self.vertices.resize(xi + 1, VertexRec::default());
            self.vmean.resize((xi + 1) * self.d_v, 0.0);
        }
        self.open.create(x, old, degree);
        let v = &mut self.vertices[xi];
        (v.degree, v.offset) = (degree, off);
        let end = (off + degree) as usize;
        let fresh = SlotRec {
            twin: UNEXPLORED,
            edge: UNEXPLORED,
            owner: x,
        };
        if self.slots.len() < end {
            self.slots.resize(end, fresh);
        }
        self.slots[off as usize..end].fill(fresh);
        self.extent.vertices = x + 1;
        self.extent.slots = end as u32;
    }

    /// Set a vertex's statistics, logging the old ones of a vertex older than the mark.
    #[inline(always)]
    pub(crate) fn set_vertex_stats(&mut self, x: u32, count: u32, mean: &[f64]) {
        let (d, xi) = (self.d_v, x as usize);
        let dst = &mut self.vmean[xi * d..(xi + 1) * d];
        if x < self.base.vertices {
            self.undo.push(Undo::Vertex {
                x,
                count: self.vertices[xi].count,
            });
            extend_short(&mut self.undo_means, dst);
        }
        copy_short(dst, mean);
        self.vertices[xi].count = count;
    }

    /// Set an edge's statistics (appending it when `e == num_edges()`), logging the old ones
    /// of an edge older than the mark. `from_slot` is `UNEXPLORED` for an existing edge
    /// (`e < num_edges()`), whose first slot stays.
    #[inline(always)]
    pub(crate) fn set_edge(&mut self, e: u32, count: u32, from_slot: u32, mean: &[f64]) {
        let (d, ei) = (self.d_e, e as usize);
        if from_slot != UNEXPLORED {
            if self.edges.len() <= ei {
                self.edges.resize(ei + 1, EdgeRec::default());
                self.emean.resize((ei + 1) * d, 0.0);
            }
            self.edges[ei].from_slot = from_slot;
            self.extent.edges = self.extent.edges.max(e + 1);
        }
        let dst = &mut self.emean[ei * d..(ei + 1) * d];
        if e < self.base.edges {
            self.undo.push(Undo::Edge {
                e,
                count: self.edges[ei].count,
            });
            extend_short(&mut self.undo_means, dst);
        }
        copy_short(dst, mean);
        self.edges[ei].count = count;
    }

    /// Twin global slot `s` with `twin` along edge `edge`, logging the old contents of a
    /// slot older than the mark.
    #[inline(always)]
    pub(crate) fn set_slot(&mut self, s: u32, twin: u32, edge: u32) {
        if s < self.base.slots {
            let old = self.slots[s as usize];
            self.undo.push(Undo::Slot {
                s,
                twin: old.twin,
                edge: old.edge,
            });
        }
        self.write_slot(s, twin, edge);
    }

    /// Write slot `s`, keeping the index of open vertices.
    #[inline(always)]
    fn write_slot(&mut self, s: u32, twin: u32, edge: u32) {
        let rec = &mut self.slots[s as usize];
        let was = rec.twin != UNEXPLORED;
        (rec.twin, rec.edge) = (twin, edge);
        if was != (twin != UNEXPLORED) {
            self.open.explored(rec.owner, !was);
        }
    }

    /// The vertices with an unexplored slot, of `degree` slots when given, in increasing
    /// order.
    pub(crate) fn open_vertices(&self, degree: Option<u32>) -> OpenVertices<'_> {
        let (degree, end) = match degree {
            None => (None, self.extent.vertices),
            Some(d) => match self.open.degree_bits(d) {
                Some(b) => (Some(b), self.extent.vertices),
                // No vertex of that degree: nothing to yield.
                None => (None, 0),
            },
        };
        OpenVertices {
            open: &self.open.open,
            degree,
            end,
            word: 0,
            bits: 0,
        }
    }
}

/// A rotation system: per vertex, per slot counter-clockwise, `None` (unexplored) or the
/// twin `(vertex, slot)`.
pub type Rotation = Vec<Vec<Option<(u32, u32)>>>;

/// Copy a short vector. Means are short (often one value), and a slice copy or an element
/// loop becomes a call to `memcpy` that costs more than the copy: the shortest lengths are
/// copied inline.
#[inline(always)]
pub(crate) fn copy_short<T: Copy>(dst: &mut [T], src: &[T]) {
    match (dst, src) {
        ([d], [s]) => *d = *s,
        ([d0, d1], [s0, s1]) => (*d0, *d1) = (*s0, *s1),
        (dst, src) => {
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = s;
            }
        }
    }
}

/// Append a short vector, the shortest lengths inline (as [`copy_short`]).
#[inline(always)]
pub(crate) fn extend_short<T: Copy>(v: &mut Vec<T>, src: &[T]) {
    match *src {
        [] => {}
        [a] => v.push(a),
        [a, b] => v.extend_from_slice(&[a, b]),
        _ => v.extend_from_slice(src),
    }
}

/// A full, independent copy of one hypothesis's map: what users read.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// `slots[x][j]`: `None` (unexplored) or the twin `(w, t)` in local slot numbers.
    pub slots: Rotation,
    pub vertex_counts: Vec<u32>,
    /// Row-major `num_vertices x d_v`.
    pub vertex_means: Vec<f64>,
    /// Per edge in creation order: `(x, s, w, t)`, `(x, s)` the slot it was first departed by.
    pub edges: Vec<(u32, u32, u32, u32)>,
    pub edge_counts: Vec<u32>,
    /// Row-major `num_edges x d_e`.
    pub edge_means: Vec<f64>,
}

impl Map {
    /// Local `(vertex, slot)` of global slot `s`.
    #[inline]
    pub fn local(&self, s: u32) -> (u32, u32) {
        let x = self.owner(s);
        (x, s - self.offset(x))
    }

    pub fn snapshot(&self) -> Snapshot {
        let n = self.extent.vertices;
        let slots = (0..n)
            .map(|x| {
                let off = self.offset(x);
                (off..off + self.degree(x))
                    .map(|s| {
                        let t = self.twin(s);
                        (t != UNEXPLORED).then(|| self.local(t))
                    })
                    .collect()
            })
            .collect();
        let ne = self.extent.edges;
        let edges = (0..ne)
            .map(|e| {
                let s = self.edge_from_slot(e);
                let (x, a) = self.local(s);
                let (w, b) = self.local(self.twin(s));
                (x, a, w, b)
            })
            .collect();
        Snapshot {
            slots,
            vertex_counts: self.vertices[..n as usize]
                .iter()
                .map(|v| v.count)
                .collect(),
            vertex_means: self.vmean[..n as usize * self.d_v].to_vec(),
            edges,
            edge_counts: self.edges[..ne as usize].iter().map(|e| e.count).collect(),
            edge_means: self.emean[..ne as usize * self.d_e].to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The open-vertex index (the open vertices and each vertex's unexplored slots) answers
    /// as a scan of the map does, through vertex creation,
    /// slot writes logged or not, marks and rewinds (a vertex id reused with another
    /// degree), and past one word of vertices.
    #[test]
    fn open_vertices_match_a_scan_of_the_map() {
        let mut map = Map::new(1, 1);
        let mut marks = Vec::new();
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = |n: u32| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed % u64::from(n)) as u32
        };
        let scan = |map: &Map, degree: Option<u32>| -> Vec<u32> {
            (0..map.num_vertices())
                .filter(|&x| degree.is_none_or(|d| map.degree(x) == d))
                .filter(|&x| {
                    let off = map.offset(x);
                    (off..off + map.degree(x)).any(|s| map.twin(s) == UNEXPLORED)
                })
                .collect()
        };
        for _ in 0..4000 {
            match next(10) {
                0..=3 if map.num_vertices() < 150 => {
                    let x = map.num_vertices();
                    map.push_vertex(x, next(4) + 1);
                }
                4..=6 => {
                    let open: Vec<u32> = (0..map.num_slots())
                        .filter(|&s| map.twin(s) == UNEXPLORED)
                        .collect();
                    if open.len() >= 2 {
                        let a = open[next(open.len() as u32) as usize];
                        let b = open[next(open.len() as u32) as usize];
                        if a != b {
                            map.set_slot(a, b, 0);
                            map.set_slot(b, a, 0);
                        }
                    }
                }
                7 | 8 => marks.push(map.mark()),
                _ => {
                    if let Some(m) = marks.pop() {
                        map.rewind(m);
                    }
                }
            }
            for degree in [None, Some(1), Some(2), Some(3), Some(4), Some(7)] {
                let got: Vec<u32> = map.open_vertices(degree).collect();
                assert_eq!(got, scan(&map, degree), "degree {degree:?}");
            }
            for x in 0..map.num_vertices() {
                let off = map.offset(x);
                let n = (off..off + map.degree(x))
                    .filter(|&s| map.twin(s) == UNEXPLORED)
                    .count();
                assert_eq!(map.unexplored_at(x) as usize, n, "vertex {x}");
            }
        }
        assert!(
            map.open.unexplored.len() > 64,
            "the test reaches a second word"
        );
    }
}
