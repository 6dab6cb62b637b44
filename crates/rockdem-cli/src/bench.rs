//! `rockdem bench`: nanoseconds per particle-step of the loading step.

use crate::Failure;
use rockdem::params::{Params, SampleKind};
use rockdem::run::Silent;
use rockdem::sample::{packing_discs, prepare, Sample};
use rockdem::walls::WallId;
use std::time::Instant;

/// Prepares a sample from `params` and returns it ready for loading.
fn sample(params: &Params) -> Result<Sample, Failure> {
    let (discs, steps) = packing_discs(params, &mut Silent)?;
    Ok(prepare(params, &discs, steps, &mut Silent)?)
}

/// Loads `sample` for `steps` steps on `threads` threads; ns per particle-step,
/// the median of three timed runs.
fn time_loading(
    sample: &Sample,
    params: &Params,
    threads: usize,
    steps: u64,
) -> Result<f64, Failure> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Failure::bad_input(format!("cannot start {threads} threads: {e}")))?;
    let mut e = sample.engine.clone();
    e.wall_mut(WallId::Top).normal_velocity = params.loading.platen_velocity;
    let n = e.particles.len() as f64;
    let mut times = Vec::new();
    pool.install(|| {
        e.run(steps / 4); // warm-up: caches, first neighbour rebuild
        for _ in 0..3 {
            let t = Instant::now();
            e.run(steps);
            times.push(t.elapsed().as_secs_f64() * 1e9 / (n * steps as f64));
        }
    });
    times.sort_by(f64::total_cmp);
    Ok(times[1])
}

pub fn run(json: bool, threads: Option<usize>, large: usize, steps: u64) -> Result<(), Failure> {
    let all = match threads {
        Some(0) => return Err(Failure::bad_input("--threads = 0: must be at least 1")),
        Some(t) => t,
        None => std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
    };
    if large < 4 {
        return Err(Failure::bad_input(format!(
            "--large = {large}: must be at least 4"
        )));
    }
    let p4k = Params::default();
    if !json {
        eprintln!("preparing the default 4000-disc sample (deposition, bonding, release) ...");
    }
    let s4k = sample(&p4k)?;
    let ns_4k = time_loading(&s4k, &p4k, 1, steps)?;

    let side = (large as f64).sqrt().ceil() as usize;
    let mut pl = Params::default();
    pl.sample.kind = SampleKind::Triangular;
    pl.sample.columns = side;
    pl.sample.rows = large.div_ceil(side);
    // no gravity: the lattice is at rest as built, no settling to wait for
    pl.gravity.g = 0.0;
    if !json {
        eprintln!(
            "preparing a bonded triangular lattice of {} discs ...",
            side * pl.sample.rows
        );
    }
    let sl = sample(&pl)?;
    let n_large = sl.engine.particles.len();
    let ns_large_1 = time_loading(&sl, &pl, 1, steps / 4)?;
    let ns_large_all = time_loading(&sl, &pl, all, steps / 4)?;
    let out = serde_json::json!({
        "ns_per_particle_step_4k_1t": ns_4k,
        "particles_large": n_large,
        "ns_per_particle_step_large_1t": ns_large_1,
        "ns_per_particle_step_large_all": ns_large_all,
        "speedup_large": ns_large_1 / ns_large_all,
        "threads": all,
        "steps": steps,
        "version": rockdem::VERSION,
    });
    if json {
        println!("{out}");
    } else {
        println!(
            "rockdem {} engine benchmark (median of 3, loading step)",
            rockdem::VERSION
        );
        println!("  bonded 4000-disc deposit, 1 thread        {ns_4k:8.1} ns / particle-step");
        println!(
            "  bonded {n_large}-disc lattice, 1 thread     {ns_large_1:8.1} ns / particle-step"
        );
        println!("  bonded {n_large}-disc lattice, {all} threads    {ns_large_all:8.1} ns / particle-step");
    }
    Ok(())
}
