//! Fixed, seeded scenarios for the benchmarks and the core's own tests: an office floor of
//! corridors on a grid with rooms as dead ends, and a noisy random walk through it.
//! Kept beside the benches so the core crate itself carries no simulator.

#![allow(dead_code)] // each including target uses part of it

/// SplitMix64: small, seedable, the same on every platform.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal by Box-Muller.
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// A complete rotation system with true features.
pub struct World {
    /// `twin[x][s] = (w, t)`.
    pub twin: Vec<Vec<(u32, u32)>>,
    /// `edge[x][s]`: index into `edge_length`.
    pub edge: Vec<Vec<usize>>,
    pub edge_length: Vec<f64>,
    pub clearance: Vec<f64>,
}

/// A `cols x rows` grid of corridor junctions, each corridor kept with probability
/// `p_corridor` (the grid stays connected through a spanning comb), and a room (a dead end)
/// hung on each junction with probability `p_room`. Lengths and clearances come from two
/// values each, so places look alike. Edge order is counter-clockwise by angle, so the
/// world is planar with its order.
pub fn office(cols: usize, rows: usize, p_corridor: f64, p_room: f64, seed: u64) -> World {
    let mut rng = Rng::new(seed);
    let id = |c: usize, r: usize| r * cols + c;
    let mut pos: Vec<(f64, f64)> = (0..rows)
        .flat_map(|r| (0..cols).map(move |c| (c as f64, r as f64)))
        .collect();
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            // The bottom row and every column form a comb that keeps the floor connected.
            if c + 1 < cols && (r == 0 || rng.uniform() < p_corridor) {
                pairs.push((id(c, r), id(c + 1, r)));
            }
            if r + 1 < rows {
                pairs.push((id(c, r), id(c, r + 1)));
            }
        }
    }
    let junctions = pos.len();
    for j in 0..junctions {
        if rng.uniform() < p_room {
            let (x, y) = pos[j];
            // Rooms sit diagonally off the junction, so they never cross a corridor.
            pos.push((x + 0.3, y + 0.3));
            pairs.push((j, pos.len() - 1));
        }
    }
    let n = pos.len();
    let mut around: Vec<Vec<(f64, usize, usize)>> = vec![Vec::new(); n]; // (angle, edge, other)
    for (e, &(a, b)) in pairs.iter().enumerate() {
        let ang = |p: usize, q: usize| (pos[q].1 - pos[p].1).atan2(pos[q].0 - pos[p].0);
        around[a].push((ang(a, b), e, b));
        around[b].push((ang(b, a), e, a));
    }
    let mut slot_of = vec![(usize::MAX, usize::MAX); pairs.len() * 2];
    for (x, list) in around.iter_mut().enumerate() {
        list.sort_by(|p, q| p.0.total_cmp(&q.0));
        for (s, &(_, e, other)) in list.iter().enumerate() {
            let end = usize::from(
                pairs[e].0 != x || (pairs[e].0 == other && slot_of[2 * e].0 != usize::MAX),
            );
            slot_of[2 * e + end] = (x, s);
        }
    }
    let mut twin = vec![Vec::new(); n];
    let mut edge = vec![Vec::new(); n];
    for x in 0..n {
        twin[x] = vec![(0, 0); around[x].len()];
        edge[x] = vec![0; around[x].len()];
    }
    for e in 0..pairs.len() {
        let (a, b) = (slot_of[2 * e], slot_of[2 * e + 1]);
        twin[a.0][a.1] = (b.0 as u32, b.1 as u32);
        twin[b.0][b.1] = (a.0 as u32, a.1 as u32);
        edge[a.0][a.1] = e;
        edge[b.0][b.1] = e;
    }
    let edge_length = (0..pairs.len())
        .map(|_| [2.0, 4.0][rng.below(2) as usize])
        .collect();
    let clearance = (0..n).map(|_| [1.0, 1.5][rng.below(2) as usize]).collect();
    World {
        twin,
        edge,
        edge_length,
        clearance,
    }
}

/// A noisy walk: `(u, degree, z_e, z_v)` per step, and `z_v0`.
pub struct Walk {
    pub initial_degree: i64,
    pub z_v0: f64,
    pub steps: Vec<(i64, i64, f64, f64)>,
}

/// A random walk that never turns straight back where it can avoid it.
pub fn walk(world: &World, steps: usize, sd: f64, seed: u64) -> Walk {
    let mut rng = Rng::new(seed ^ 0xA5A5_5A5A);
    let (mut x, mut arrival) = (0usize, 0u32);
    let deg0 = world.twin[0].len() as i64;
    let z_v0 = world.clearance[0] + sd * rng.normal();
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        let d = world.twin[x].len() as u64;
        let u = if d > 1 { 1 + rng.below(d - 1) } else { 0 };
        let s = ((arrival as u64 + u) % d) as usize;
        let (w, t) = world.twin[x][s];
        let z_e = world.edge_length[world.edge[x][s]] + sd * rng.normal();
        x = w as usize;
        arrival = t;
        let z_v = world.clearance[x] + sd * rng.normal();
        out.push((u as i64, world.twin[x].len() as i64, z_e, z_v));
    }
    Walk {
        initial_degree: deg0,
        z_v0,
        steps: out,
    }
}

/// The true hypothesis of a walk after all its steps (MODEL.md section 6): vertices numbered
/// by first visit, slot `j` of vertex `x` the world slot `(s_x + j) mod deg(x)`, `s_x` the
/// slot `x` was first entered by. Returns `(slots, vertex, arrival)` in the form of
/// `Snapshot::slots`.
pub fn true_hypothesis(world: &World, walk: &Walk) -> (topo_slam_core::Rotation, u32, u32) {
    let n = world.twin.len();
    let mut id = vec![u32::MAX; n];
    let mut first = vec![0u32; n];
    let mut order = vec![0usize];
    id[0] = 0;
    let (mut x, mut arrival) = (0usize, 0u32);
    let mut explored = vec![Vec::new(); n];
    for (x, row) in world.twin.iter().enumerate() {
        explored[x] = vec![false; row.len()];
    }
    for &(u, _, _, _) in &walk.steps {
        let d = world.twin[x].len() as i64;
        let s = ((i64::from(arrival) + u).rem_euclid(d)) as usize;
        let (w, t) = world.twin[x][s];
        explored[x][s] = true;
        explored[w as usize][t as usize] = true;
        if id[w as usize] == u32::MAX {
            id[w as usize] = order.len() as u32;
            first[w as usize] = t;
            order.push(w as usize);
        }
        x = w as usize;
        arrival = t;
    }
    let local = |x: usize, s: u32| {
        let d = world.twin[x].len() as u32;
        (s + d - first[x]) % d
    };
    let slots = order
        .iter()
        .map(|&x| {
            let d = world.twin[x].len() as u32;
            (0..d)
                .map(|j| {
                    let s = (first[x] + j) % d;
                    explored[x][s as usize].then(|| {
                        let (w, t) = world.twin[x][s as usize];
                        (id[w as usize], local(w as usize, t))
                    })
                })
                .collect()
        })
        .collect();
    (slots, id[x], local(x, arrival))
}
