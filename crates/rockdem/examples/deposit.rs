use rockdem::params::Params;
use rockdem::run::Silent;
fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let sets: Vec<_> = args
        .iter()
        .map(|a| rockdem::params::parse_set(a).unwrap())
        .collect();
    let p = Params::from_toml("", &sets).unwrap();
    let t = std::time::Instant::now();
    let r = rockdem::sample::deposit(&p, &rockdem::sample::generate(&p), &mut Silent);
    match r {
        Ok(k) => println!(
            "{:?} steps {} ratio {:.2e} werr {:.2e} in {:?}",
            args,
            k.steps,
            k.force_ratio,
            k.weight_error,
            t.elapsed()
        ),
        Err(e) => println!("{:?} {e}", args),
    }
}
