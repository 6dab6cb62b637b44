//! Settled packings kept for reuse. The deposit is most of a single test's steps
//! (270 680 of the default `rockdem ucs`'s 352 480) and depends only on the inputs
//! that [`rockdem::study::packing_params`] keeps, so a packing is made once and
//! reused by every test that shares them, bit for bit: the file holds every disc
//! at full precision.
//!
//! One file per packing, `<dir>/<fingerprint>.toml`, named by the fingerprint of
//! its parameters and checked against them when loaded. A study keeps its own
//! under `DIR/packings/`; `rockdem ucs` keeps them in a user cache ([`user_cache`]).

use crate::study::write_atomic;
use crate::Failure;
use rockdem::params::Params;
use rockdem::particles::Disc;
use rockdem::study::{fingerprint, packing_params};
use std::fs;
use std::path::{Path, PathBuf};

#[derive(serde::Serialize, serde::Deserialize)]
struct PackingFile {
    version: String,
    fingerprint: String,
    /// The configuration the packing was made from.
    params: Params,
    deposition_steps: u64,
    /// How many discs follow: a file cut between two of them is still valid TOML.
    disc_count: usize,
    discs: Vec<Disc>,
}

/// Where the packing of `p` is kept in `dir`.
pub fn path(dir: &Path, p: &Params) -> PathBuf {
    file(dir, &fingerprint(&packing_params(p)))
}

/// The file of the packing with fingerprint `fp` in `dir`.
fn file(dir: &Path, fp: &str) -> PathBuf {
    dir.join(format!("{fp}.toml"))
}

/// The packing of `p` kept in `dir`, if there is one (only reads). A file that
/// cannot be read, is corrupt, or was made from another configuration is an error
/// naming the file.
pub fn load(dir: &Path, p: &Params) -> Result<Option<(Vec<Disc>, u64)>, Failure> {
    let pp = packing_params(p);
    let fp = fingerprint(&pp);
    let path = file(dir, &fp);
    let text = match fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => {
            return Err(Failure::bad_input(format!(
                "cached packing {} cannot be read ({e}); delete it to make it anew",
                path.display()
            )))
        }
    };
    let f: PackingFile = toml::from_str(&text).map_err(|e| {
        Failure::bad_input(format!(
            "cached packing {} is corrupt ({}); delete it to make it anew",
            path.display(),
            crate::study::one_line(e.message())
        ))
    })?;
    if f.discs.len() != f.disc_count {
        return Err(Failure::bad_input(format!(
            "cached packing {} is corrupt (it holds {} of its {} discs); delete it to make it anew",
            path.display(),
            f.discs.len(),
            f.disc_count
        )));
    }
    if f.params != pp || f.fingerprint != fp {
        return Err(Failure::bad_input(format!(
            "cached packing {} was made from another configuration; delete it to make it anew",
            path.display()
        )));
    }
    Ok(Some((f.discs, f.deposition_steps)))
}

/// Keeps the packing of `p` in `dir` (written atomically; `dir` must exist).
pub fn store(dir: &Path, p: &Params, discs: &[Disc], steps: u64) -> Result<(), Failure> {
    let pp = packing_params(p);
    let fp = fingerprint(&pp);
    let path = file(dir, &fp);
    let f = PackingFile {
        version: rockdem::VERSION.into(),
        fingerprint: fp,
        params: pp,
        deposition_steps: steps,
        disc_count: discs.len(),
        discs: discs.to_vec(),
    };
    write_atomic(
        &path,
        toml::to_string(&f).expect("packing serializes").as_bytes(),
    )
}

/// The environment variable that sets the user cache: a directory, or `off`.
pub const CACHE_VAR: &str = "ROCKDEM_PACKING_CACHE";

/// The user cache of `rockdem ucs`: `$ROCKDEM_PACKING_CACHE` (`off`: none), else
/// `$XDG_CACHE_HOME/rockdem/packings`, else `$HOME/.cache/rockdem/packings`
/// (`None` without a home).
pub fn user_cache() -> Option<PathBuf> {
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
    if let Some(v) = var(CACHE_VAR) {
        return (v != "off").then(|| PathBuf::from(v));
    }
    var("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| var("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .map(|c| c.join("rockdem").join("packings"))
}

/// Where a test's packing came from.
pub enum Source {
    /// Loaded from this file.
    Cached(PathBuf),
    /// Deposited now (and kept in this file, if it could be written).
    Made(Option<PathBuf>),
    /// A triangular lattice: built, not deposited, so nothing to keep.
    Lattice,
}

impl Source {
    /// One line for the summary and the terminal.
    pub fn describe(&self) -> String {
        match self {
            Source::Cached(f) => format!("from the cache {}", f.display()),
            Source::Made(Some(f)) => format!("deposited, kept in {}", f.display()),
            Source::Made(None) => "deposited (not cached)".into(),
            Source::Lattice => "triangular lattice (built, not deposited)".into(),
        }
    }
}

/// The packing of `p` through the user cache `cache`: loaded when it is there,
/// else made (with `obs` seeing the deposit) and kept. The cache is a convenience,
/// never a reason to fail: a damaged file or an unwritable directory is a warning
/// on stderr, and the packing is made anew.
pub fn through_cache(
    cache: Option<&Path>,
    p: &Params,
    obs: &mut dyn rockdem::run::Observer,
) -> Result<(Vec<Disc>, u64, Source), rockdem::run::RunError> {
    if p.sample.kind == rockdem::params::SampleKind::Triangular {
        let (discs, steps) = rockdem::sample::packing_discs(p, obs)?;
        return Ok((discs, steps, Source::Lattice));
    }
    if let Some(dir) = cache {
        match load(dir, p) {
            Ok(Some((discs, steps))) => return Ok((discs, steps, Source::Cached(path(dir, p)))),
            Ok(None) => {}
            Err(f) => eprintln!("rockdem: warning: {}; making the packing anew", f.message),
        }
    }
    let (discs, steps) = rockdem::sample::packing_discs(p, obs)?;
    let kept = cache.and_then(|dir| {
        let r = fs::create_dir_all(dir)
            .map_err(|e| Failure::bad_input(format!("{}: {e}", dir.display())))
            .and_then(|()| store(dir, p, &discs, steps));
        match r {
            Ok(()) => Some(path(dir, p)),
            Err(f) => {
                eprintln!(
                    "rockdem: warning: the packing was not cached ({}); set {CACHE_VAR} to a writable directory, or to off",
                    f.message
                );
                None
            }
        }
    });
    Ok((discs, steps, Source::Made(kept)))
}
