//! Same configuration and seed: bit-identical results, whatever the thread count.

use rockdem::engine::Engine;
use rockdem::params::{Params, SampleKind};
use rockdem::particles::Particles;
use rockdem::walls::WallId;

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// A bonded lattice large enough for the parallel path (four blocks of discs,
/// pairs crossing between them), loaded hard enough to break bonds, stepped on
/// `threads` threads.
fn loaded_lattice(threads: usize) -> Engine {
    let mut p = Params::default();
    p.sample.kind = SampleKind::Triangular;
    p.sample.columns = 100;
    p.sample.rows = 130;
    p.contact.dcrit_ratio = 2e-5;
    p.contact.kt_ratio = 0.3;
    p.contact.rotation = true;
    p.time.dt_factor = 0.2;
    let discs = rockdem::sample::triangular(&p);
    let mut e = Engine::new(
        Particles::from_discs(&discs, p.sample.density, p.sample.thickness),
        rockdem::sample::test_config(&p),
    );
    assert!(
        e.particles.len() >= 3 * rockdem::neighbors::MIN_BLOCK,
        "exercise the parallel path with several blocks"
    );
    e.bond_all();
    let (_, top) = e.particles.y_extent();
    e.set_wall(WallId::Bottom, 0.0);
    e.set_wall(WallId::Top, top);
    e.wall_mut(WallId::Top).normal_velocity = 20.0;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| e.run(600));
    e
}

#[test]
fn one_and_two_threads_give_the_same_bits() {
    let a = loaded_lattice(1);
    let b = loaded_lattice(2);
    let (pa, pb) = (&a.particles, &b.particles);
    assert_eq!(bits(&pa.x), bits(&pb.x));
    assert_eq!(bits(&pa.y), bits(&pb.y));
    assert_eq!(bits(&pa.vx), bits(&pb.vx));
    assert_eq!(bits(&pa.omega), bits(&pb.omega));
    assert_eq!(bits(&pa.fy), bits(&pb.fy));
    assert_eq!(a.contacts.bonded, b.contacts.bonded);
    assert_eq!(bits(&a.contacts.xi), bits(&b.contacts.xi));
    assert_eq!(a.breaks, b.breaks);
    assert!(!a.breaks.is_empty(), "the test should break bonds");
    assert_eq!(
        a.wall(WallId::Top).fy.to_bits(),
        b.wall(WallId::Top).fy.to_bits()
    );
    assert_eq!(a.stats, b.stats);
}

/// Newton's third law across blocks: with no wall and no gravity, the force on
/// every disc is the sum of its pair forces, +f as a pair's i and -f as its j,
/// whether the pair lies inside one block or crosses into another.
#[test]
fn every_disc_feels_the_sum_of_its_pair_forces_across_blocks() {
    let mut p = Params::default();
    p.sample.kind = SampleKind::Triangular;
    p.sample.columns = 128;
    p.sample.rows = 2 * rockdem::neighbors::MIN_BLOCK / 128 + 20;
    p.gravity.g = 0.0;
    p.contact.rotation = true;
    let discs = rockdem::sample::triangular(&p);
    let mut e = Engine::new(
        Particles::from_discs(&discs, p.sample.density, p.sample.thickness),
        rockdem::sample::test_config(&p),
    );
    e.bond_all();
    // a deterministic velocity field that strains and spins the lattice
    for q in 0..e.particles.len() {
        let (x, y) = (e.particles.x[q], e.particles.y[q]);
        e.particles.vx[q] = 1e-3 * (y * 0.013).sin();
        e.particles.vy[q] = 1e-3 * (x * 0.021).cos();
    }
    e.run(20);
    e.step();
    let (pp, c) = (&e.particles, &e.contacts);
    assert!(!c.cross_fx.is_empty(), "some pairs cross a block boundary");
    let n = pp.len();
    let (mut fx, mut fy) = (vec![0.0; n], vec![0.0; n]);
    for k in 0..c.len() {
        let (i, j) = (c.i[k] as usize, c.j[k] as usize);
        fx[i] += c.fx[k];
        fy[i] += c.fy[k];
        fx[j] -= c.fx[k];
        fy[j] -= c.fy[k];
    }
    let scale = c.fx.iter().chain(&c.fy).fold(0.0f64, |m, f| m.max(f.abs()));
    assert!(scale > 0.0, "the pairs carry force");
    for q in 0..n {
        assert!(
            (pp.fx[q] - fx[q]).abs() <= 1e-12 * scale && (pp.fy[q] - fy[q]).abs() <= 1e-12 * scale,
            "disc {q}: engine ({}, {}) against the pair sum ({}, {})",
            pp.fx[q],
            pp.fy[q],
            fx[q],
            fy[q]
        );
    }
}

fn small_run() -> rockdem::ucs::UcsResult {
    let mut p = Params::default();
    p.sample.particles = 200;
    p.sample.width = 250.0;
    p.sample.height = 500.0;
    p.loading.platen_velocity = 2.0;
    rockdem::ucs::run(&p, &mut rockdem::run::Silent).unwrap()
}

#[test]
fn two_runs_with_the_same_seed_are_bit_identical() {
    let (a, b) = (small_run(), small_run());
    assert_eq!(a.curve.len(), b.curve.len());
    for (x, y) in a.curve.iter().zip(&b.curve) {
        assert_eq!(x.stress_yy_pa.to_bits(), y.stress_yy_pa.to_bits());
        assert_eq!(x.platen_stress_pa.to_bits(), y.platen_stress_pa.to_bits());
        assert_eq!(x.bonds_intact, y.bonds_intact);
    }
    assert_eq!(a.breaks, b.breaks);
    assert_eq!(a.prep, b.prep);
}
