//! The hypothesis tree in a checkpoint: its nodes in an order where every parent comes
//! before its children, renumbered from 0 (the root).

use std::collections::HashMap;

use super::codec::{Decoder, Encoder};
use super::validate::{check_delta, check_fresh};
use crate::error::Result;
use crate::map::Extent;
use crate::tree::{Change, Delta, DeltaRef, EdgeEntry, Node, NodeId, SlotEntry, Tree, VertexEntry};

/// Write the tree; returns each live node's position in the written order, by arena
/// index, so that the leaves can be written as positions.
pub(super) fn encode_tree(tree: &Tree, out: &mut Encoder) -> HashMap<usize, u32> {
    let mut order: HashMap<usize, u32> = HashMap::with_capacity(tree.num_nodes());
    let mut listed = Vec::with_capacity(tree.num_nodes());
    let mut chain = Vec::new();
    for id in tree.ids() {
        let mut n = Some(id);
        while let Some(x) = n.filter(|x| !order.contains_key(&x.index())) {
            chain.push(x);
            n = tree.node(x).parent();
        }
        while let Some(x) = chain.pop() {
            order.insert(x.index(), listed.len() as u32);
            listed.push(x);
        }
    }
    out.u32(tree.d_e() as u32);
    out.u32(listed.len() as u32);
    for &id in &listed {
        let n = tree.node(id);
        out.u32(n.parent().map_or(u32::MAX, |p| order[&p.index()]));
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
        out.f64(n.log_arrival);
        encode_change(n.change(), || tree.fresh_means(id), || tree.delta(id), out);
    }
    order
}

/// A node's change, with a fresh node's new means or a merged node's delta.
fn encode_change<'a>(
    change: &Change,
    means: impl FnOnce() -> &'a [f64],
    delta: impl FnOnce() -> DeltaRef<'a>,
    out: &mut Encoder,
) {
    let u32s = |out: &mut Encoder, xs: &[u32]| xs.iter().for_each(|&x| out.u32(x));
    match change {
        Change::Move {
            edge,
            edge_count,
            vertex_count,
        } => {
            out.u8(0);
            u32s(out, &[*edge, *edge_count, *vertex_count]);
            out.f64s(means());
        }
        Change::NewVertex { slot, degree } => {
            out.u8(1);
            u32s(out, &[*slot, *degree]);
            out.f64s(means());
        }
        Change::Closure {
            slot,
            twin,
            vertex_count,
        } => {
            out.u8(2);
            u32s(out, &[*slot, *twin, *vertex_count]);
            out.f64s(means());
        }
        Change::Merged(_) => {
            let d = delta();
            out.u8(3);
            out.u32(d.vertices().count() as u32);
            for v in d.vertices() {
                u32s(out, &[v.x, v.degree, v.offset, v.count]);
            }
            out.f64s(d.vertex_means());
            out.u32(d.slots().count() as u32);
            for e in d.slots() {
                u32s(out, &[e.s, e.twin, e.edge]);
            }
            out.u32(d.edges().count() as u32);
            for e in d.edges() {
                u32s(out, &[e.e, e.count, e.from_slot]);
            }
            out.f64s(d.edge_means());
        }
    }
}

/// Read a tree written by [`encode_tree`]; returns it with the ids in written order.
/// Checks what can be checked locally (parents first, sizes, ids in range); the tracker's
/// maps are checked once every node is in (`validate::check_maps`).
pub(super) fn decode_tree(
    input: &mut Decoder<'_>,
    d_v: usize,
    version: u32,
) -> Result<(Tree, Vec<NodeId>)> {
    let d_e = input.u32()? as usize;
    let stride = d_e + d_v;
    let n = input.count(29)?;
    if n == 0 {
        return Err(input.fail("it holds no hypothesis"));
    }
    let mut tree = Tree::empty(d_e, d_v);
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
        let log_arrival = if version >= 3 { input.f64()? } else { 0.0 };
        let change = decode_change(input, &mut tree, extent)?;
        let mut fresh_means = None;
        if !matches!(change, Change::Merged(_)) {
            fresh_means = Some(input.f64s(stride)?);
            let Some(p) = parent else {
                return Err(input.fail("the root is not a merged node"));
            };
            check_fresh(&change, extent, tree.node(p).extent).map_err(|what| input.fail(what))?;
        }
        if f[0] >= extent.vertices {
            return Err(input.fail("a node's vertex is outside its map"));
        }
        let node = Node::new(parent, f[0], f[1], extent, (log_lik, log_arrival), change);
        ids.push(tree.insert(node, fresh_means.as_deref()));
    }
    Ok((tree, ids))
}

/// A node's change (without a fresh node's means, which follow it).
/// A merged node's delta goes into `tree`'s pool.
fn decode_change(input: &mut Decoder<'_>, tree: &mut Tree, extent: Extent) -> Result<Change> {
    Ok(match input.u8()? {
        0 => Change::Move {
            edge: input.u32()?,
            edge_count: input.u32()?,
            vertex_count: input.u32()?,
        },
        1 => Change::NewVertex {
            slot: input.u32()?,
            degree: input.u32()?,
        },
        2 => Change::Closure {
            slot: input.u32()?,
            twin: input.u32()?,
            vertex_count: input.u32()?,
        },
        3 => {
            let d = decode_delta(input, tree.d_e(), tree.d_v())?;
            check_delta(&d.as_ref(), extent).map_err(|what| input.fail(what))?;
            tree.pool(&d)
        }
        _ => return Err(input.fail("a node has an unknown kind of change")),
    })
}

fn decode_delta(input: &mut Decoder<'_>, d_e: usize, d_v: usize) -> Result<Delta> {
    let mut d = Delta::default();
    let vertices = input.count(16)?;
    for _ in 0..vertices {
        let mut v = [0u32; 4];
        for x in &mut v {
            *x = input.u32()?;
        }
        d.push_vertex(VertexEntry {
            x: v[0],
            degree: v[1],
            offset: v[2],
            count: v[3],
        });
    }
    let vertex_means = input.f64s(vertices * d_v)?;
    for _ in 0..input.count(12)? {
        let (a, b, c) = (input.u32()?, input.u32()?, input.u32()?);
        d.push_slot(SlotEntry {
            s: a,
            twin: b,
            edge: c,
        });
    }
    let edges = input.count(12)?;
    for _ in 0..edges {
        let (a, b, c) = (input.u32()?, input.u32()?, input.u32()?);
        d.push_edge(EdgeEntry {
            e: a,
            count: b,
            from_slot: c,
        });
    }
    let edge_means = input.f64s(edges * d_e)?;
    d.set_means(vertex_means, edge_means);
    Ok(d)
}
