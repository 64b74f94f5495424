//! The hypothesis tree in a checkpoint: its nodes in an order where every parent comes
//! before its children, renumbered from 0 (the root).

use std::collections::HashMap;

use super::codec::{Decoder, Encoder};
use super::validate::{check_delta, check_fresh};
use crate::error::Result;
use crate::map::Extent;
use crate::tree::{Change, Delta, EdgeEntry, Node, NodeId, SlotEntry, Tree, VertexEntry};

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
        encode_change(n.change(), || tree.fresh_means(id), out);
    }
    order
}

/// A node's change, with a fresh node's new means.
fn encode_change<'a>(change: &Change, means: impl FnOnce() -> &'a [f64], out: &mut Encoder) {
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
        Change::Merged(d) => {
            out.u8(3);
            out.u32(d.vertices.len() as u32);
            for v in &d.vertices {
                u32s(out, &[v.x, v.degree, v.offset, v.count]);
            }
            out.f64s(&d.vertex_means);
            out.u32(d.slots.len() as u32);
            for e in &d.slots {
                u32s(out, &[e.s, e.twin, e.edge]);
            }
            out.u32(d.edges.len() as u32);
            for e in &d.edges {
                u32s(out, &[e.e, e.count, e.from_slot]);
            }
            out.f64s(&d.edge_means);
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
        let change = decode_change(input, extent, d_e, d_v)?;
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
fn decode_change(
    input: &mut Decoder<'_>,
    extent: Extent,
    d_e: usize,
    d_v: usize,
) -> Result<Change> {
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
            let d = decode_delta(input, d_e, d_v)?;
            check_delta(&d, extent).map_err(|what| input.fail(what))?;
            Change::Merged(Box::new(d))
        }
        _ => return Err(input.fail("a node has an unknown kind of change")),
    })
}

fn decode_delta(input: &mut Decoder<'_>, d_e: usize, d_v: usize) -> Result<Delta> {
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
    Ok(d)
}
