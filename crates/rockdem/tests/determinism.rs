//! Same configuration and seed: bit-identical results, whatever the thread count.

use rockdem::engine::Engine;
use rockdem::params::{Params, SampleKind};
use rockdem::particles::Particles;
use rockdem::walls::WallId;

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// A bonded lattice large enough for the parallel path (several chunks), loaded
/// hard enough to break bonds, stepped on `threads` threads.
fn loaded_lattice(threads: usize) -> Engine {
    let mut p = Params::default();
    p.sample.kind = SampleKind::Triangular;
    p.sample.columns = 100;
    p.sample.rows = 90;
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
        e.particles.len() >= 4 * rockdem::engine::CHUNK,
        "exercise the parallel path"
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
