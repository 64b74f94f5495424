//! Edge-ordered planarity (MODEL.md section 4.3, after Vijayan and Wigderson): a rotation
//! system is planar with its given cyclic orders iff face tracing gives `V - E + F = 2` per
//! connected component. Unexplored slots are pendant stubs: they keep their place in the
//! cyclic order but are skipped when tracing.
//!
//! Two forms share one face tracer: [`genus`], a full check of any rotation system, and
//! [`Faces`], the incremental test of the expansion: a loop closure of a planar parent is
//! planar iff its two corners lie on the same face, so one face is traced per parent (the
//! departure corner's) and each closure then costs a scan of its vertex's slots.

use crate::error::{Error, Result};
use crate::map::{Map, UNEXPLORED};

const NONE: u32 = u32::MAX;

/// Genus of a rotation system given per vertex, per slot (counter-clockwise) as `None`
/// (unexplored) or the twin `(vertex, slot)`: the sum over connected components of
/// `(2 - V + E - F) / 2`. Zero iff the map is planar with its edge order.
pub fn genus(slots: &[Vec<Option<(u32, u32)>>]) -> Result<u32> {
    let flat = Flat::of(slots)?;
    let (face, faces) = flat.faces();
    let n = slots.len();
    // Components over explored edges (union-find on vertices).
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut a: usize) -> usize {
        while p[a] != a {
            p[a] = p[p[a]];
            a = p[a];
        }
        a
    }
    let explored = || (0..flat.twin.len()).filter(|&s| flat.twin[s] != NONE);
    for s in explored() {
        let a = find(&mut parent, flat.owner[s] as usize);
        let b = find(&mut parent, flat.owner[flat.twin[s] as usize] as usize);
        parent[a] = b;
    }
    // Per component root: V, explored half-edges, faces.
    let mut v = vec![0i64; n];
    let mut half = vec![0i64; n];
    let mut f = vec![0i64; n];
    for x in 0..n {
        let r = find(&mut parent, x);
        v[r] += 1;
    }
    let mut counted = vec![false; faces as usize];
    for s in explored() {
        let r = find(&mut parent, flat.owner[s] as usize);
        half[r] += 1;
        let l = face[s] as usize;
        if !counted[l] {
            counted[l] = true;
            f[r] += 1;
        }
    }
    let mut g = 0i64;
    for r in 0..n {
        if v[r] == 0 || half[r] == 0 {
            continue; // not a root, or a lone vertex: a sphere with one point
        }
        let chi = v[r] - half[r] / 2 + f[r];
        g += (2 - chi) / 2;
    }
    Ok(g as u32)
}

/// A rotation system with global slot numbers: vertex `x` owns `offset[x]..offset[x + 1]`.
struct Flat {
    offset: Vec<usize>,
    /// The twin of each slot, `NONE` when unexplored.
    twin: Vec<u32>,
    owner: Vec<u32>,
}

impl Flat {
    /// The rotation system `slots`, whose twins must exist and be mutual.
    fn of(slots: &[Vec<Option<(u32, u32)>>]) -> Result<Flat> {
        let n = slots.len();
        let mut offset = Vec::with_capacity(n + 1);
        offset.push(0usize);
        for row in slots {
            offset.push(offset.last().expect("offsets start at 0") + row.len());
        }
        let total = offset[n];
        let mut twin = vec![NONE; total];
        let mut owner = vec![0u32; total];
        for (x, row) in slots.iter().enumerate() {
            for (s, t) in row.iter().enumerate() {
                owner[offset[x] + s] = x as u32;
                let Some((w, b)) = *t else { continue };
                let (w, b) = (w as usize, b as usize);
                if w >= n || b >= slots[w].len() {
                    return Err(Error::invalid(
                        "slots",
                        format!("slot ({x}, {s}) is twinned with ({w}, {b}), which does not exist"),
                    ));
                }
                if (w, b) == (x, s) {
                    return Err(Error::invalid(
                        "slots",
                        format!("slot ({x}, {s}) is twinned with itself"),
                    ));
                }
                if slots[w][b] != Some((x as u32, s as u32)) {
                    return Err(Error::invalid(
                        "slots",
                        format!("slot ({x}, {s}) is twinned with ({w}, {b}), but ({w}, {b}) is not twinned back"),
                    ));
                }
                twin[offset[x] + s] = (offset[w] + b) as u32;
            }
        }
        Ok(Flat {
            offset,
            twin,
            owner,
        })
    }

    /// The face of every explored half-edge (`NONE` for the others), and how many faces
    /// there are: traced from every half-edge not yet on one.
    fn faces(&self) -> (Vec<u32>, u32) {
        let next = |t: u32| {
            let x = self.owner[t as usize] as usize;
            let (off, end) = (self.offset[x] as u32, self.offset[x + 1] as u32);
            next_explored(off, end, t, |h| self.twin[h as usize] != NONE)
                .expect("a slot that is a twin is explored")
        };
        let mut face = vec![NONE; self.twin.len()];
        let mut faces = 0u32;
        for start in 0..self.twin.len() as u32 {
            if self.twin[start as usize] != NONE && face[start as usize] == NONE {
                trace_face(
                    start,
                    |h| self.twin[h as usize],
                    next,
                    |h| face[h as usize] = faces,
                );
                faces += 1;
            }
        }
        (face, faces)
    }
}

/// The next explored slot after global slot `s` among the slots `off..end` of its vertex,
/// cyclically (`s` itself when it is the only one), or `None` when none is explored.
#[inline]
fn next_explored(off: u32, end: u32, s: u32, explored: impl Fn(u32) -> bool) -> Option<u32> {
    // Forward from the slot after `s`, wrapping once, without a division per slot.
    (s + 1..end).chain(off..=s).find(|&t| explored(t))
}

/// Walk the face of explored half-edge `start` with `phi(h) = next(twin(h))`, visiting each
/// of its half-edges once. `phi` is a permutation when twins are mutual, so this ends.
#[inline]
fn trace_face(
    start: u32,
    twin: impl Fn(u32) -> u32,
    next: impl Fn(u32) -> u32,
    mut visit: impl FnMut(u32),
) {
    let mut h = start;
    loop {
        visit(h);
        h = next(twin(h));
        if h == start {
            break;
        }
    }
}

/// The face of one corner of the map the working map is positioned at, for testing the
/// loop closures of one parent: a closure from that corner is planar iff the other corner
/// lies on the same face. Tracing the one face costs its length, not the map's size; the
/// stamp buffer is kept between parents.
#[derive(Default)]
pub(crate) struct Faces {
    stamp: Vec<u32>,
    epoch: u32,
    /// The corner's vertex has no explored slot: it lies in every face.
    everywhere: bool,
    /// With the face test: the marked face's half-edges `h_0, h_1, ...` (`h_0` leaves the
    /// marked corner's vertex right after the corner) give each one's place `i`
    /// (`place[h]`), and `open_before[i]` counts the corners with an unexplored slot among
    /// those before `h_1 ..= h_i` (the marked corner itself is not counted).
    place: Vec<u32>,
    open_before: Vec<u32>,
}

/// The next explored slot after global slot `s` at its vertex in `map`. Always inlined:
/// called once per half-edge of a traced face and once per closure.
#[inline(always)]
fn next_explored_in(map: &Map, s: u32) -> Option<u32> {
    let x = map.owner(s);
    let off = map.offset(x);
    next_explored(off, off + map.degree(x), s, |t| map.twin(t) != UNEXPLORED)
}

/// The slot after `s` at its vertex, cyclically (explored or not).
#[inline]
fn cyclic_next(map: &Map, s: u32) -> u32 {
    let x = map.owner(s);
    let off = map.offset(x);
    if s + 1 == off + map.degree(x) {
        off
    } else {
        s + 1
    }
}

/// The slot before `s` at its vertex, cyclically.
#[inline]
fn cyclic_prev(map: &Map, s: u32) -> u32 {
    let x = map.owner(s);
    let off = map.offset(x);
    if s == off {
        off + map.degree(x) - 1
    } else {
        s - 1
    }
}

/// [`next_explored`] for slots of one vertex asked in increasing order, reusing the last
/// answer while it still holds: a vertex's closures cost one pass over its slots, not one
/// scan per open slot (quadratic in the degree; found by the fuzzer at degree 65536).
#[derive(Debug, Default)]
pub(crate) struct NextExplored {
    /// The last slot asked about and its answer.
    last: Option<(u32, Option<u32>)>,
}

impl NextExplored {
    fn after(&mut self, s: u32, scan: impl FnOnce() -> Option<u32>) -> Option<u32> {
        let found = match self.last {
            // Nothing is explored between `prev` and `h` (cyclically), and `s` lies there.
            Some((prev, h)) if prev < s && h.is_none_or(|h| h <= prev || h > s) => h,
            _ => scan(),
        };
        self.last = Some((s, found));
        found
    }
}

impl Faces {
    /// Bytes held on the heap.
    pub(crate) fn heap_bytes(&self) -> usize {
        use crate::arena::heap_bytes;
        heap_bytes(&self.stamp) + heap_bytes(&self.place) + heap_bytes(&self.open_before)
    }

    /// Mark the face that the corner of unexplored slot `slot` lies in: the face of the
    /// half-edge `(x, succ_x(slot))` (MODEL.md 4.3).
    /// With `shape` (the face test) it also records the face's half-edges in order and
    /// which corners hold unexplored slots.
    pub(crate) fn mark_corner(&mut self, map: &Map, slot: u32, shape: bool) {
        let total = map.num_slots() as usize;
        if self.stamp.len() < total {
            self.stamp.resize(total, 0);
        }
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            // The stamps wrapped: start them afresh.
            self.stamp.iter_mut().for_each(|x| *x = 0);
            self.epoch = 1;
        }
        let Some(start) = next_explored_in(map, slot) else {
            self.everywhere = true;
            return;
        };
        self.everywhere = false;
        if shape {
            self.trace_shape(map, start);
            return;
        }
        let (stamp, epoch) = (&mut self.stamp, self.epoch);
        trace_face(
            start,
            |h| map.twin(h),
            |t| next_explored_in(map, t).expect("a twin's vertex has an explored slot"),
            |h| stamp[h as usize] = epoch,
        );
    }

    /// [`Faces::mark_corner`]'s trace with the face test, from half-edge `start`. Apart, so
    /// that the plain trace stays small enough to be inlined where closures are made.
    #[inline(never)]
    fn trace_shape(&mut self, map: &Map, start: u32) {
        let total = map.num_slots() as usize;
        if self.place.len() < total {
            self.place.resize(total, 0);
        }
        self.open_before.clear();
        let (stamp, epoch) = (&mut self.stamp, self.epoch);
        let (mut h, mut open) = (start, 0u32);
        loop {
            stamp[h as usize] = epoch;
            self.place[h as usize] = self.open_before.len() as u32;
            self.open_before.push(open);
            let t = map.twin(h);
            let u = next_explored_in(map, t).expect("a twin's vertex has an explored slot");
            if u == start {
                break;
            }
            if u != cyclic_next(map, t) {
                open += 1;
            }
            h = u;
        }
    }

    /// With the face test (after [`Faces::mark_corner`] with `shape`): whether twinning
    /// the marked corner's slot `slot` with unexplored slot `other` closes a face shorter
    /// than `min_face`: a face of the new map none of whose corners holds an unexplored
    /// slot (docs/model.md 8.14). `next` is `other`'s [`Faces::join`] answer, the
    /// explored slot after it (`None` when its vertex has none).
    pub(crate) fn closes_short(
        &self,
        map: &Map,
        slot: u32,
        other: u32,
        next: Option<u32>,
        min_face: u32,
    ) -> bool {
        let shut = |a: u32, b: u32| cyclic_next(map, a) == b;
        if self.everywhere {
            // A vertex with no explored slot joined to itself: a loop, one face of length
            // 1 each side, closed when no slot lies between its ends on that side.
            return min_face > 1 && (shut(slot, other) || shut(other, slot));
        }
        let Some(h) = next else {
            // `other`'s vertex has no explored slot: it hangs on the marked corner. (In a
            // tracker's connected maps only the root before its first edge has none, and
            // that is `everywhere`; the rule is kept exact for any map.)
            return self.dead_end_short(map, slot, map.degree(map.owner(other)), min_face);
        };
        let len = self.open_before.len() as u32;
        let last = self.open_before[len as usize - 1];
        let tight_before = |a: u32| map.twin(cyclic_prev(map, a)) != UNEXPLORED;
        let tight_after = |a: u32| map.twin(cyclic_next(map, a)) != UNEXPLORED;
        let j = self.place[h as usize];
        if j == 0 {
            // A loop within the marked corner: `p` before `q` in it. The loop's inside is a
            // face of length 1; the rest of the marked face gains the loop's edge.
            let h0 = next_explored_in(map, slot).expect("the marked corner has a next slot");
            let d = map.degree(map.owner(slot));
            let ahead = |a: u32| (a + d - slot) % d;
            let (p, q) = if ahead(other) < ahead(h0) {
                (slot, other)
            } else {
                (other, slot)
            };
            return (min_face > 1 && shut(p, q))
                || (len + 1 < min_face && last == 0 && tight_before(p) && tight_after(q));
        }
        // The new edge splits the face in two: `(other -> slot), h_0 .. h_(j-1)` and
        // `(slot -> other), h_j .. h_(len-1)`.
        let first = j + 1 < min_face
            && tight_after(slot)
            && self.open_before[j as usize - 1] == 0
            && tight_before(other);
        let second = len - j + 1 < min_face
            && tight_after(other)
            && last == self.open_before[j as usize]
            && tight_before(slot);
        first || second
    }

    /// With the face test (after [`Faces::mark_corner`] with `shape`): whether hanging a
    /// vertex of `degree` slots, none explored before (a new vertex), on the marked
    /// corner's slot `slot` closes a face shorter than `min_face`. Only a dead end can: the
    /// marked face, two half-edges longer, closes when the dead end filled its last open
    /// corner.
    pub(crate) fn dead_end_short(&self, map: &Map, slot: u32, degree: u32, min_face: u32) -> bool {
        if degree != 1 {
            return false;
        }
        if self.everywhere {
            // The first edge: a face of length 2, closed when both ends are dead ends.
            return min_face > 2 && map.degree(map.owner(slot)) == 1;
        }
        let len = self.open_before.len() as u32;
        len + 2 < min_face
            && self.open_before[len as usize - 1] == 0
            && map.twin(cyclic_prev(map, slot)) != UNEXPLORED
            && map.twin(cyclic_next(map, slot)) != UNEXPLORED
    }

    /// Whether twinning the marked corner's slot with unexplored slot `other` keeps the map
    /// planar: `other`'s corner lies on the marked face, or one of them lies in every face.
    /// `Some(after)` when it does, `after` the explored slot after `other` (`None` when
    /// one of them lies in every face). `next` serves the slots of one vertex, asked in
    /// increasing order.
    #[inline]
    pub(crate) fn join(
        &self,
        map: &Map,
        other: u32,
        next: &mut NextExplored,
    ) -> Option<Option<u32>> {
        if self.everywhere {
            return Some(None);
        }
        match next.after(other, || next_explored_in(map, other)) {
            Some(h) => (self.stamp[h as usize] == self.epoch).then_some(Some(h)),
            None => Some(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reused answers are the scans', for every pattern of explored slots and every
    /// increasing run of questions (here all slots, and every other one).
    #[test]
    fn next_explored_reuses_only_answers_that_hold() {
        for pattern in 0u32..(1 << 7) {
            let (off, end) = (3u32, 10u32);
            let explored = |t: u32| pattern >> (t - off) & 1 == 1;
            for stride in [1, 2] {
                let mut next = NextExplored::default();
                for s in (off..end).step_by(stride) {
                    let want = next_explored(off, end, s, explored);
                    let got = next.after(s, || next_explored(off, end, s, explored));
                    assert_eq!(got, want, "pattern {pattern:07b}, slot {s}");
                }
            }
        }
    }

    fn rs(rows: &[&[Option<(u32, u32)>]]) -> Vec<Vec<Option<(u32, u32)>>> {
        rows.iter().map(|r| r.to_vec()).collect()
    }

    #[test]
    fn bouquets_of_two_loops() {
        // Nested loops 0-1 and 2-3 at one vertex: planar. Interleaved 0-2, 1-3: a torus.
        let nested = rs(&[&[Some((0, 1)), Some((0, 0)), Some((0, 3)), Some((0, 2))]]);
        let crossed = rs(&[&[Some((0, 2)), Some((0, 3)), Some((0, 0)), Some((0, 1))]]);
        assert_eq!(genus(&nested), Ok(0));
        assert_eq!(genus(&crossed), Ok(1));
    }

    #[test]
    fn k4_planar_and_twisted() {
        // K4 drawn with 0 in the middle of triangle 1, 2, 3 (counter-clockwise).
        let planar = rs(&[
            &[Some((1, 0)), Some((2, 0)), Some((3, 0))],
            &[Some((0, 0)), Some((3, 2)), Some((2, 1))],
            &[Some((0, 1)), Some((1, 2)), Some((3, 1))],
            &[Some((0, 2)), Some((2, 2)), Some((1, 1))],
        ]);
        assert_eq!(genus(&planar), Ok(0));
        // Reverse the order at vertex 0: planar as a graph, not with this order (Fig. 2b).
        let mut twisted = planar.clone();
        twisted[0] = vec![Some((1, 0)), Some((3, 0)), Some((2, 0))];
        twisted[2][0] = Some((0, 2));
        twisted[3][0] = Some((0, 1));
        assert_eq!(genus(&twisted), Ok(1));
    }

    #[test]
    fn stubs_and_lone_vertices_do_not_count() {
        let map = rs(&[&[None, Some((1, 0)), None], &[Some((0, 1))], &[None, None]]);
        assert_eq!(genus(&map), Ok(0));
    }

    #[test]
    fn rejects_broken_twins() {
        assert!(genus(&rs(&[&[Some((0, 0))]])).is_err());
        assert!(genus(&rs(&[&[Some((1, 0))]])).is_err());
        assert!(genus(&rs(&[&[Some((0, 1)), None]])).is_err());
    }
}
