//! `rockdem study` on a real SLURM cluster: the smoke study as an `sbatch --array`
//! job on a single-node cluster started by `scripts/slurm-local.sh`, merged by
//! `report`, must equal the same study run locally.
//!
//! Needs root and Debian's SLURM packages (the script installs them), so it is
//! ignored by default. Run it with
//!
//! ```text
//! cargo test --release -p rockdem-cli --test slurm -- --ignored
//! ```

mod common;
use common::results_without_wall;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/slurm-local.sh")
}

fn sh(cmd: &mut Command) -> String {
    let out = cmd.output().expect("spawn");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{cmd:?} failed:\n{text}");
    text
}

/// Stops the cluster however the test ends.
struct Cluster {
    base: PathBuf,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new(script())
            .arg("down")
            .env("ROCKDEM_SLURM", &self.base)
            .status();
    }
}

#[test]
#[ignore = "needs root and SLURM: cargo test -p rockdem-cli --test slurm -- --ignored"]
fn smoke_study_as_a_slurm_array_equals_the_local_study() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path().join("cluster");
    sh(Command::new(script()).arg("install"));
    let cluster = Cluster { base: base.clone() };
    sh(Command::new(script())
        .arg("up")
        .env("ROCKDEM_SLURM", &cluster.base));
    let conf = base.join("slurm.conf");
    let exe = env!("CARGO_BIN_EXE_rockdem");

    // the cluster's study: plan, sbatch --array --wait, report
    let dir = tmp.path().join("cluster-study");
    let d = dir.to_str().unwrap();
    sh(Command::new(exe).args(["study", "plan", d, "--preset", "smoke"]));
    sh(Command::new(exe).args([
        "study",
        "slurm",
        d,
        "--time",
        "00:10:00",
        "--max-parallel",
        "2",
    ]));
    let submitted = sh(Command::new("sbatch")
        .args(["--wait", dir.join("study.sbatch").to_str().unwrap()])
        .env("SLURM_CONF", &conf));
    assert!(submitted.contains("Submitted batch job"), "{submitted}");
    let logs = fs::read_dir(dir.join("slurm")).unwrap().count();
    assert_eq!(
        logs, 8,
        "one log per array task: one task per friction group"
    );
    let report = sh(Command::new(exe).args(["study", "report", d]));
    assert!(report.contains("16 runs aggregated, 0 missing"), "{report}");
    drop(cluster);

    // the same study on this machine, in one process
    let local = tmp.path().join("local-study");
    sh(Command::new(exe).args([
        "study",
        "--preset",
        "smoke",
        "--out",
        local.to_str().unwrap(),
    ]));
    assert_eq!(results_without_wall(&dir), results_without_wall(&local));
    for f in ["summary.csv", "fits.csv"] {
        assert_eq!(
            fs::read_to_string(dir.join(f)).unwrap(),
            fs::read_to_string(local.join(f)).unwrap(),
            "{f}"
        );
    }
}
