//! Times the loading step on a bonded triangular lattice, for profiling:
//! `cargo run --release -p rockdem --example lattice_step -- DISCS STEPS THREADS`
//! (defaults 1000000 500 1). Prints ns per particle-step of three timed runs and
//! the neighbour rebuilds they took.
use rockdem::run::Silent;
use rockdem::walls::WallId;

fn main() {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().expect("a whole number"))
        .collect();
    let (discs, steps, threads) = (
        a.first().copied().unwrap_or(1_000_000),
        a.get(1).copied().unwrap_or(500) as u64,
        a.get(2).copied().unwrap_or(1),
    );
    let p = rockdem::sample::benchmark_lattice(discs);
    let (d, dep) = rockdem::sample::packing_discs(&p, &mut Silent).expect("a lattice");
    let mut s = rockdem::sample::prepare(&p, d, dep, &mut Silent).expect("bonded");
    let e = &mut s.engine;
    e.wall_mut(WallId::Top).normal_velocity = p.loading.platen_velocity;
    let n = e.particles.len() as f64;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("threads");
    pool.install(|| {
        e.run(steps / 4);
        for _ in 0..3 {
            let r0 = e.search.rebuilds;
            let t = std::time::Instant::now();
            e.run(steps);
            let ns = t.elapsed().as_secs_f64() * 1e9 / (n * steps as f64);
            println!(
                "{ns:.1} ns/particle-step, {} rebuilds",
                e.search.rebuilds - r0
            );
        }
    });
}
