use rockdem::params::Params;
use rockdem::run::Silent;
use rockdem::walls::WallId;
fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let sets: Vec<_> = args
        .iter()
        .map(|a| rockdem::params::parse_set(a).unwrap())
        .collect();
    let p = Params::from_toml("", &sets).unwrap();
    let (discs, dep) = rockdem::sample::packing_discs(&p, &mut Silent).unwrap();
    let s = rockdem::sample::prepare(&p, &discs, dep, &mut Silent).unwrap();
    let mut e = s.engine;
    let ymax = s.report.y_max_m;
    let y0 = e.particles.y.clone();
    e.wall_mut(WallId::Top).normal_velocity = p.loading.platen_velocity;
    let steps = (0.002 * ymax / p.loading.platen_velocity / e.config.dt) as u64;
    e.run(steps);
    let top = e.wall(WallId::Top).position();
    println!("platen disp {} strain {}", ymax - top, (ymax - top) / ymax);
    let nb = 10;
    for b in 0..nb {
        let lo = ymax * b as f64 / nb as f64;
        let hi = ymax * (b + 1) as f64 / nb as f64;
        let sel: Vec<usize> = (0..y0.len())
            .filter(|&i| y0[i] >= lo && y0[i] < hi)
            .collect();
        let mean_u: f64 =
            sel.iter().map(|&i| e.particles.y[i] - y0[i]).sum::<f64>() / sel.len() as f64;
        println!("{:.0}-{:.0}: n {} mean uy {:.4}", lo, hi, sel.len(), mean_u);
    }
    let c = &e.contacts;
    let (mut sh, mut tn) = (0, 0);
    let _ = (&mut sh, &mut tn);
    println!("bonds {}", c.bonds());
}
