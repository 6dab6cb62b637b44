use rockdem::params::Params;
use rockdem::run::{Control, Observer, Progress};
struct P(std::time::Instant, u64);
impl Observer for P {
    fn progress(&mut self, p: &Progress) -> Control {
        self.1 += 1;
        if self.1 % 100 == 0 {
            eprintln!(
                "{:?} {:?} step {} ratio {:.3e} strain {:.5} stress {:.3e}",
                self.0.elapsed(),
                p.stage,
                p.step,
                p.force_ratio,
                p.strain,
                p.stress_pa
            );
        }
        Control::Continue
    }
}
fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let sets: Vec<_> = args
        .iter()
        .map(|a| rockdem::params::parse_set(a).unwrap())
        .collect();
    let p = Params::from_toml("", &sets).unwrap();
    let t = std::time::Instant::now();
    let mut obs = P(t, 0);
    let (discs, dep) = rockdem::sample::packing_discs(&p, &mut obs).unwrap();
    eprintln!("deposit {} steps in {:?}", dep, t.elapsed());
    let s = rockdem::sample::prepare(&p, &discs, dep, &mut obs).unwrap();
    eprintln!("prep {:?} in {:?}", s.report, t.elapsed());
    let r = rockdem::ucs::run_ucs(&p, s, &mut obs).unwrap();
    eprintln!(
        "ucs {:?} E {:?} steps {} tens {} shear {} in {:?}",
        r.paper.analysis.ucs_pa,
        r.paper.analysis.youngs_modulus_pa,
        r.steps,
        r.curve.last().unwrap().bonds_broken_tensile,
        r.curve.last().unwrap().bonds_broken_shear,
        t.elapsed()
    );
    let mut out = String::new();
    for c in &r.curve {
        out.push_str(&format!(
            "{} {} {} {} {} {} {} {} {}\n",
            c.strain,
            c.stress_yy_pa,
            c.platen_stress_pa,
            c.bonds_broken_tensile,
            c.bonds_broken_shear,
            c.kinetic_energy_j,
            c.x_max_m - c.x_min_m,
            c.axial_strain_mid,
            c.lateral_strain_mid
        ));
    }
    std::fs::write("/tmp/curve.txt", out).unwrap();
    eprintln!(
        "platen {:?} E {:?} nu {:?} peak strain {:?}",
        r.platen.analysis.ucs_pa,
        r.platen.analysis.youngs_modulus_pa,
        r.paper.poisson_ratio,
        r.paper.analysis.peak_strain
    );
}
