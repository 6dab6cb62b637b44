//! Pictures, snapshots, VTK files and `rockdem render`, exercised through the
//! built executable on a small triangular lattice.
//!
//! One compression test (with `--vtk-every`, `--snapshot-every` and `--animate`)
//! is shared by the tests of this file; its files are read back with independent
//! decoders: `png` for the pictures and `vtkio` for the VTK files.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use tempfile::TempDir;
use vtkio::model::{Attribute, DataSet, Piece, UnstructuredGridPiece, VertexNumbers};

const EXIT_BAD_INPUT: i32 = 2;
/// A VTK frame every this many records.
const VTK_EVERY: usize = 3;
/// A snapshot every this many records.
const SNAPSHOT_EVERY: usize = 2;

const LATTICE: [&str; 5] = [
    "sample.kind=triangular",
    "sample.columns=12",
    "sample.rows=12",
    "gravity.g=0",
    "loading.platen_velocity=5",
];

fn run(cwd: &Path, args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rockdem"))
        .current_dir(cwd)
        .env("RUST_BACKTRACE", "0")
        .env("ROCKDEM_PACKING_CACHE", "off")
        .args(args)
        .output()
        .expect("the rockdem executable starts")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn describe(args: &[String], out: &Output) -> String {
    format!(
        "rockdem {}\n  exit status: {:?}\n  stdout: {}\n  stderr: {}",
        args.join(" "),
        out.status.code(),
        text(&out.stdout),
        text(&out.stderr)
    )
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// The shared run: its directory and what it printed.
struct Run {
    _tmp: TempDir,
    dir: PathBuf,
    stdout: String,
}

fn shared_run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("temporary directory");
        let dir = tmp.path().join("out");
        let mut args = strings(&["ucs"]);
        for s in LATTICE {
            args.extend(strings(&["--set", s]));
        }
        args.extend(strings(&[
            "--vtk-every",
            &VTK_EVERY.to_string(),
            "--snapshot-every",
            &SNAPSHOT_EVERY.to_string(),
            "--animate",
            "--out",
            dir.to_str().expect("UTF-8 path"),
        ]));
        let started = std::time::Instant::now();
        let out = run(tmp.path(), &args);
        let secs = started.elapsed().as_secs_f64();
        assert_eq!(out.status.code(), Some(0), "{}", describe(&args, &out));
        assert!(secs < 30.0, "the lattice run took {secs:.1} s");
        eprintln!("lattice run with pictures took {secs:.2} s");
        Run {
            _tmp: tmp,
            dir,
            stdout: text(&out.stdout),
        }
    })
}

/// Rows of a CSV file after its `#` lines, split at commas; the header first.
fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    let t = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    t.lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

/// Column `name` of a CSV file (header row first).
fn column(rows: &[Vec<String>], name: &str) -> Vec<String> {
    let k = rows[0]
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {:?}", rows[0]));
    rows[1..].iter().map(|r| r[k].clone()).collect()
}

fn numbers(v: &[String]) -> Vec<f64> {
    v.iter()
        .map(|s| s.parse::<f64>().expect("a number"))
        .collect()
}

/// Decodes a PNG file: (width, height, distinct colours).
fn decode_png(path: &Path) -> (u32, u32, usize) {
    let file = fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{} is not a PNG: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size().expect("buffer size")];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    let bytes = &buf[..info.buffer_size()];
    let channels = info.color_type.samples();
    let mut colours: Vec<&[u8]> = bytes.chunks(channels).collect();
    colours.sort_unstable();
    colours.dedup();
    (info.width, info.height, colours.len())
}

fn assert_picture(path: &Path) -> (u32, u32) {
    let (w, h, colours) = decode_png(path);
    assert!(w >= 200 && h >= 200, "{}: {w} x {h}", path.display());
    assert!(colours > 16, "{}: only {colours} colours", path.display());
    (w, h)
}

/// The inline piece of a `.vtu` file.
fn read_vtu(path: &Path) -> UnstructuredGridPiece {
    let vtk = vtkio::Vtk::import(path)
        .unwrap_or_else(|e| panic!("vtkio cannot read {}: {e:?}", path.display()));
    match vtk.data {
        DataSet::UnstructuredGrid { mut pieces, .. } => {
            assert_eq!(pieces.len(), 1, "{}", path.display());
            match pieces.remove(0) {
                Piece::Inline(p) => *p,
                _ => panic!("{}: piece is not inline", path.display()),
            }
        }
        _ => panic!("{} is not an UnstructuredGrid", path.display()),
    }
}

/// Array `name` of the point (or cell) data, as f64.
fn array(attrs: &[Attribute], name: &str) -> Vec<f64> {
    attrs
        .iter()
        .find_map(|a| match a {
            Attribute::DataArray(d) if d.name == name => Some(d.data.clone()),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no array {name}"))
        .cast_into::<f64>()
        .expect("numbers")
}

/// `(time, file)` of every data set of a `.pvd` collection.
fn read_pvd(path: &Path) -> Vec<(f64, String)> {
    let t = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(t.contains("<VTKFile type=\"Collection\""), "{t}");
    let attr = |line: &str, name: &str| {
        let start = line.find(&format!("{name}=\"")).expect("attribute") + name.len() + 2;
        line[start..start + line[start..].find('"').expect("closing quote")].to_string()
    };
    t.lines()
        .filter(|l| l.contains("<DataSet"))
        .map(|l| (attr(l, "timestep").parse().expect("time"), attr(l, "file")))
        .collect()
}

#[test]
fn run_writes_every_picture_and_they_decode() {
    let r = shared_run();
    for name in [
        "curve.png",
        "sample_peak.png",
        "sample_end.png",
        "cracks.png",
        "rose.png",
    ] {
        assert_picture(&r.dir.join(name));
    }
    let svg = fs::read_to_string(r.dir.join("curve.svg")).expect("curve.svg");
    assert!(svg.starts_with("<svg") && svg.contains("axial strain (%)"));
    assert!(fs::metadata(r.dir.join("snapshots.bin")).unwrap().len() > 1000);
    // no staging directory left beside the results
    let parent: Vec<String> = fs::read_dir(r.dir.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(parent, vec!["out".to_string()]);
}

#[test]
fn animation_frames_have_one_size_and_even_dimensions() {
    let r = shared_run();
    let mut frames: Vec<PathBuf> = fs::read_dir(r.dir.join("frames"))
        .expect("frames/")
        .map(|e| e.unwrap().path())
        .collect();
    frames.sort();
    let records = csv_rows(&r.dir.join("curve.csv")).len() - 1;
    // one per snapshot: every SNAPSHOT_EVERY records, the end, perhaps the peak
    let periodic = records.div_ceil(SNAPSHOT_EVERY);
    assert!(
        (periodic..=periodic + 2).contains(&frames.len()),
        "{} frames for {records} records",
        frames.len()
    );
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(
            f.file_name().unwrap().to_string_lossy(),
            format!("frame_{k:05}.png")
        );
    }
    let size = assert_picture(&frames[0]);
    assert_eq!(size.0 % 2, 0);
    assert_eq!(size.1 % 2, 0);
    assert_eq!(assert_picture(frames.last().unwrap()), size);
    assert!(r
        .stdout
        .contains("ffmpeg -framerate 10 -i frames/frame_%05d.png -pix_fmt yuv420p cracks.mp4"));
}

#[test]
fn crack_counts_match_the_breaks() {
    let r = shared_run();
    let breaks = csv_rows(&r.dir.join("breaks.csv"));
    let modes = column(&breaks, "mode");
    let tensile = modes.iter().filter(|m| *m == "tensile").count();
    let cracks = csv_rows(&r.dir.join("cracks.csv"));
    let t: f64 = numbers(&column(&cracks, "tensile")).iter().sum();
    let s: f64 = numbers(&column(&cracks, "shear")).iter().sum();
    assert!(!modes.is_empty(), "the lattice test breaks bonds");
    assert_eq!(t as usize, tensile);
    assert_eq!((t + s) as usize, modes.len());
    let cumulative = numbers(&column(&cracks, "cumulative"));
    assert_eq!(*cumulative.last().unwrap() as usize, modes.len());
    // the bins tile the strain range
    let from = numbers(&column(&cracks, "strain_from"));
    let to = numbers(&column(&cracks, "strain_to"));
    assert_eq!(from[0], 0.0);
    for k in 1..from.len() {
        assert_eq!(from[k], to[k - 1]);
    }
}

/// What curve.csv says at the record of time `t`: (tensile, shear) breaks so far.
fn breaks_at(curve: &[Vec<String>], t: f64) -> (usize, usize) {
    let times = numbers(&column(curve, "time_s"));
    let k = (0..times.len())
        .min_by(|&a, &b| (times[a] - t).abs().total_cmp(&(times[b] - t).abs()))
        .unwrap();
    assert!(
        (times[k] - t).abs() <= 1e-9 * t.abs().max(1.0),
        "no record at t = {t}"
    );
    let col = |n: &str| numbers(&column(curve, n))[k] as usize;
    (col("bonds_broken_tensile"), col("bonds_broken_shear"))
}

#[test]
fn vtk_files_read_back_with_vtkio() {
    let r = shared_run();
    let vtk = r.dir.join("vtk");
    let curve = csv_rows(&r.dir.join("curve.csv"));
    let records = curve.len() - 1;
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(r.dir.join("summary.json")).unwrap()).unwrap();
    let particles = summary["particles"].as_u64().unwrap() as usize;
    let bonds0 = summary["bonds_initial"].as_u64().unwrap() as usize;
    let final_rows = csv_rows(&r.dir.join("particles_final.csv"));
    let radius0: f64 = column(&final_rows, "radius_m")[0].parse().unwrap();
    assert_eq!(breaks_at(&curve, 0.0), (0, 0), "no break before loading");

    let sets = ["particles", "bonds", "platens"].map(|n| read_pvd(&vtk.join(format!("{n}.pvd"))));
    let frames =
        records.div_ceil(VTK_EVERY) + usize::from(!(records - 1).is_multiple_of(VTK_EVERY));
    for set in &sets {
        assert_eq!(set.len(), frames, "{set:?}");
        assert_eq!(set[0].0, 0.0);
        assert!(set.windows(2).all(|w| w[1].0 > w[0].0), "times increase");
    }
    let [particle_set, bond_set, platen_set] = &sets;
    for (((time, file), (btime, bfile)), (_, pfile)) in
        particle_set.iter().zip(bond_set).zip(platen_set)
    {
        let p = read_vtu(&vtk.join(file));
        assert_eq!(p.num_points(), particles, "{file}");
        assert_eq!(p.cells.num_cells(), particles, "{file}");
        let radius = array(&p.data.point, "radius");
        assert_eq!(radius.len(), particles);
        assert!(
            (radius[0] - radius0).abs() <= 1e-6 * radius0,
            "{file}: radius"
        );
        assert_eq!(array(&p.data.point, "stress").len(), 9 * particles);
        assert_eq!(array(&p.data.point, "velocity").len(), 3 * particles);
        let (tensile, shear) = breaks_at(&curve, *time);
        let broken: f64 = array(&p.data.point, "broken_bonds").iter().sum();
        assert_eq!(
            broken as usize,
            2 * (tensile + shear),
            "{file}: broken bonds"
        );

        assert_eq!(btime, time);
        let b = read_vtu(&vtk.join(bfile));
        assert_eq!(b.num_points(), particles, "{bfile}");
        assert_eq!(
            b.cells.num_cells(),
            bonds0,
            "{bfile}: one line per initial bond"
        );
        match &b.cells.cell_verts {
            VertexNumbers::XML {
                connectivity,
                offsets,
            } => {
                assert_eq!(connectivity.len(), 2 * bonds0);
                assert_eq!(offsets.last().copied(), Some(2 * bonds0 as u64));
                assert!(connectivity.iter().all(|&v| (v as usize) < particles));
            }
            other => panic!("{bfile}: {other:?}"),
        }
        let state = array(&b.data.cell, "state");
        let mode = array(&b.data.cell, "mode");
        let count = |v: &[f64], x: f64| v.iter().filter(|&&a| a == x).count();
        assert_eq!(count(&state, 0.0), tensile + shear, "{bfile}: broken cells");
        assert_eq!(count(&mode, 1.0), tensile, "{bfile}: tensile cells");
        assert_eq!(count(&mode, 2.0), shear, "{bfile}: shear cells");
        assert_eq!(array(&b.data.cell, "normal_force").len(), bonds0);

        let platens = read_vtu(&vtk.join(pfile));
        assert_eq!((platens.num_points(), platens.cells.num_cells()), (4, 2));
    }
}

#[test]
fn render_draws_every_field_at_the_nearest_state() {
    let r = shared_run();
    let dir = r.dir.to_str().unwrap();
    for (at, field, name) in [
        ("0.5%", "broken", "render_strain_0.005_broken.png"),
        ("0.004", "syy", "render_strain_0.004_syy.png"),
        ("peak", "sxx", "render_strain_peak_sxx.png"),
        ("end", "sxy", "render_strain_end_sxy.png"),
        ("0", "speed", "render_strain_0_speed.png"),
        ("1%", "displacement", "render_strain_0.01_displacement.png"),
    ] {
        let args = strings(&["render", dir, "--at-strain", at, "--field", field]);
        let out = run(r.dir.parent().unwrap(), &args);
        let what = describe(&args, &out);
        assert_eq!(out.status.code(), Some(0), "{what}");
        assert!(text(&out.stdout).contains("at strain"), "{what}");
        assert_picture(&r.dir.join(name));
    }
    // the default field is syy
    let args = strings(&["render", dir, "--at-strain", "0.01"]);
    assert_eq!(run(r.dir.parent().unwrap(), &args).status.code(), Some(0));
    assert!(r.dir.join("render_strain_0.01_syy.png").is_file());
}

/// Runs `rockdem render ARGS` in a scratch directory holding `snapshots` (if
/// any) and checks: exit code 2, one error line containing every needle,
/// nothing on stdout, nothing written.
fn assert_render_rejected(snapshots: Option<&[u8]>, args: &[&str], needles: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("results");
    fs::create_dir(&dir).unwrap();
    if let Some(bytes) = snapshots {
        fs::write(dir.join("snapshots.bin"), bytes).unwrap();
    }
    let mut full = strings(&["render"]);
    full.extend(args.iter().map(|a| a.replace("DIR", dir.to_str().unwrap())));
    let out = run(tmp.path(), &full);
    let what = describe(&full, &out);
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{what}");
    assert!(out.stdout.is_empty(), "{what}");
    let stderr = text(&out.stderr);
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one line: {what}");
    assert!(lines[0].starts_with("rockdem: error: "), "{what}");
    for n in needles {
        assert!(lines[0].contains(n), "{n:?} missing: {what}");
    }
    let left: Vec<_> = fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.len() <= 1, "render wrote {left:?}: {what}");
}

#[test]
fn render_rejects_bad_input_with_exit_2() {
    let r = shared_run();
    let good = fs::read(r.dir.join("snapshots.bin")).unwrap();
    let g = Some(good.as_slice());
    assert_render_rejected(
        None,
        &["DIR/missing", "--at-strain", "0.001"],
        &["missing", "does not exist"],
    );
    assert_render_rejected(None, &["DIR", "--at-strain", "0.001"], &["snapshots.bin"]);
    assert_render_rejected(
        Some(b"garbage"),
        &["DIR", "--at-strain", "0.001"],
        &["snapshots.bin", "magic"],
    );
    assert_render_rejected(
        Some(&good[..good.len() - 7]),
        &["DIR", "--at-strain", "0.001"],
        &["snapshots.bin", "truncated"],
    );
    let mut bad_header = good.clone();
    bad_header[20] ^= 0x55;
    assert_render_rejected(
        Some(&bad_header),
        &["DIR", "--at-strain", "0.001"],
        &["snapshots.bin"],
    );
    assert_render_rejected(
        g,
        &["DIR", "--at-strain", "0.001", "--field", "pressure"],
        &["pressure", "syy"],
    );
    assert_render_rejected(g, &["DIR", "--at-strain", "0.5"], &["0.5", "out of range"]);
    assert_render_rejected(
        g,
        &["DIR", "--at-strain", "-0.01"],
        &["-0.01", "out of range"],
    );
    assert_render_rejected(g, &["DIR", "--at-strain", "lots"], &["lots", "peak"]);
    assert_render_rejected(g, &["DIR", "--at-strain", "NaN"], &["NaN"]);
}

#[test]
fn zero_frame_intervals_are_rejected_before_any_work() {
    for flag in ["--vtk-every", "--snapshot-every"] {
        let tmp = tempfile::tempdir().unwrap();
        let args = strings(&["ucs", flag, "0", "--out", "out"]);
        let out = run(tmp.path(), &args);
        let what = describe(&args, &out);
        assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{what}");
        assert!(text(&out.stderr).contains(flag), "{what}");
        assert!(text(&out.stderr).contains("at least 1"), "{what}");
        assert_eq!(fs::read_dir(tmp.path()).unwrap().count(), 0, "{what}");
    }
}
