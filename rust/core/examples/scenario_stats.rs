#[path = "../../../benches/scenario.rs"]
mod scenario;
use topo_slam_core::{Noise, Options, Tracker};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (c, r, steps, sd, gate, tau, pl): (usize, usize, usize, f64, f64, f64, bool) = (
        args[1].parse().unwrap(),
        args[2].parse().unwrap(),
        args[3].parse().unwrap(),
        args[4].parse().unwrap(),
        args[5].parse().unwrap(),
        args[6].parse().unwrap(),
        args[7] == "1",
    );
    let world = scenario::office(c, r, 0.6, 0.5, 7);
    let walk = scenario::walk(&world, steps, sd, 1);
    let mut o = Options::new(
        Noise::isotropic("e", sd * sd).unwrap(),
        Noise::isotropic("v", sd * sd).unwrap(),
    );
    o.gate = if gate > 0.0 { Some(gate) } else { None };
    o.posterior_threshold = tau;
    o.planarity = pl;
    let mut t = Tracker::new(walk.initial_degree, &[walk.z_v0], o).unwrap();
    let (mut peak, mut scored, mut created, mut bytes_at_peak) = (0, 0, 0, 0);
    let start = std::time::Instant::now();
    for &(u, d, ze, zv) in &walk.steps {
        let r = match t.step(u, d, &[ze], &[zv]) {
            Ok(r) => r,
            Err(e) => {
                println!("{e}");
                break;
            }
        };
        scored += r.created - r.pruned_degree;
        created += r.created;
        if r.leaves > peak {
            peak = r.leaves;
            bytes_at_peak = t.tree_bytes();
            println!(
                "peak {} nodes {} bytes {}",
                peak,
                t.num_nodes(),
                bytes_at_peak
            );
        }
    }
    let el = start.elapsed().as_secs_f64();
    println!("vertices {} peak {peak} scored {scored} created {created} time {el:.4}s  {:.2} M scored/s, bytes/leaf at peak {:.0}, nodes {}", world.twin.len(), scored as f64 / el / 1e6, bytes_at_peak as f64 / peak as f64, t.num_nodes());
}
