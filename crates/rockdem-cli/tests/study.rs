//! `rockdem study`: the smoke study end to end, resuming after a kill, bad input.

mod common;
use common::{results_without_wall, rockdem, text, EXIT_RUN_FAILED};
use std::fs;
use std::path::Path;
use std::process::{Command, Stdio};

#[test]
fn smoke_study_survives_a_kill_and_matches_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = tmp.path().join("whole");
    let out = rockdem(&[
        "study",
        "--preset",
        "smoke",
        "--jobs",
        "2",
        "--vtk-case",
        "c003-r1",
        "--vtk-every",
        "20",
        "--out",
        whole.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("16 runs aggregated, 0 missing"),
        "{}",
        text(&out.stdout)
    );
    let rows = results_without_wall(&whole);
    assert_eq!(rows.len(), 17, "header + 16 runs");
    assert!(rows[0].ends_with(",stop_reason"), "{}", rows[0]);
    assert!(rows[1..]
        .iter()
        .all(|r| r.ends_with(",StressDrop") || r.ends_with(",MaxStrain")));
    // the paper's figures: fig1 with its two panels, fig2 with E and UCS against
    // each of the three parameters
    for f in ["fig1.png", "fig2.png"] {
        let png = fs::read(whole.join(f)).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{f}");
    }
    let fig1 = fs::read_to_string(whole.join("fig1.svg")).unwrap();
    assert!(fig1.contains("d_crit/a_max = 0.01") && fig1.contains("k_t/k_n = 0.5"));
    assert!(fig1.contains("axial strain (%)") && fig1.contains("(MPa)"));
    let fig2 = fs::read_to_string(whole.join("fig2.svg")).unwrap();
    for label in [
        "UCS (MPa)",
        "E (GPa)",
        "d_crit/a_max",
        "k_t/k_n",
        "least-squares fit",
    ] {
        assert!(fig2.contains(label), "fig2 lacks {label}");
    }
    let summary = fs::read_to_string(whole.join("summary.csv")).unwrap();
    assert_eq!(
        summary.lines().filter(|l| !l.starts_with('#')).count(),
        9,
        "header + 8 combinations"
    );
    let fits = fs::read_to_string(whole.join("fits.csv")).unwrap();
    assert!(
        fits.contains("ucs_pa,contact.mu") && fits.contains("youngs_modulus_pa,contact.kt_ratio")
    );
    assert!(whole.join("curves/c000.csv").is_file());
    // the chosen run has its VTK frames and pictures, the others only their record
    assert!(whole.join("runs/c003-r1/vtk/particles.pvd").is_file());
    assert!(whole.join("runs/c003-r1/sample_end.png").is_file());
    assert!(!whole.join("runs/c000-r0/vtk").exists());
    // a run that differs from the one before it in mu only continued that one's
    // state from before friction first mattered; rerun from scratch, it is the same
    let summary = |case: &str| -> serde_json::Value {
        let path = whole.join("runs").join(case).join("summary.json");
        serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
    };
    let branch = &summary("c001-r0")["branch"];
    assert_eq!(branch["from"], "c000-r0", "{branch}");
    assert!(branch["loading_steps"].as_u64().unwrap() > 0, "{branch}");
    assert!(summary("c000-r0").get("branch").is_none());
    assert!(
        summary("c003-r1").get("branch").is_none(),
        "a case with pictures runs from the start"
    );
    let out = rockdem(&["reproduce", whole.join("runs/c001-r0").to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("bit-identical"),
        "{}",
        text(&out.stdout)
    );
    let out = rockdem(&[
        "study",
        "--preset",
        "smoke",
        "--vtk-case",
        "c999-r9",
        "--out",
        whole.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("--vtk-case = c999-r9"));
    assert_eq!(
        fs::read_dir(whole.join("packings")).unwrap().count(),
        2,
        "one packing per realization"
    );

    // kill a second study mid-way, then resume it
    let killed = tmp.path().join("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_rockdem"))
        .args([
            "study",
            "--preset",
            "smoke",
            "--jobs",
            "2",
            "--out",
            killed.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    loop {
        let done = fs::read_dir(killed.join("runs"))
            .map(|d| d.count())
            .unwrap_or(0);
        if done >= 4 || t0.elapsed().as_secs() > 600 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let out = rockdem(&["study", "report", killed.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("missing"),
        "{}",
        text(&out.stdout)
    );
    let out = rockdem(&[
        "study",
        "--preset",
        "smoke",
        "--jobs",
        "2",
        "--out",
        killed.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(
        results_without_wall(&killed),
        rows,
        "same results as the uninterrupted study"
    );
    // no staging directories left behind by the finished study
    for e in fs::read_dir(killed.join("runs")).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().to_string();
        assert!(name.starts_with('c'), "stray {name}");
    }

    // a different study into the same directory is refused, nothing lost
    let out = rockdem(&[
        "study",
        "--preset",
        "paper",
        "--out",
        whole.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("different study"),
        "{}",
        text(&out.stderr)
    );
    assert_eq!(results_without_wall(&whole), rows);

    // a corrupt run file is named when found
    fs::write(whole.join("runs/c000-r0/summary.json"), b"{ not json").unwrap();
    let out = rockdem(&["study", "report", whole.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("c000-r0") && text(&out.stderr).contains("corrupt"));
}

#[test]
fn bad_study_files_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        ("[vary]\n\"contact.muu\" = [0.1]\n", "contact.mu"),
        ("[vary]\n\"contact.mu\" = []\n", "non-empty"),
        ("realizations = 0\n", "study.realizations"),
        ("[vary]\n\"contact.mu\" = [\"a\"]\n", "contact.mu"),
    ];
    for (i, (body, needle)) in cases.iter().enumerate() {
        let f = tmp.path().join(format!("s{i}.toml"));
        fs::write(&f, body).unwrap();
        let dir = tmp.path().join(format!("d{i}"));
        let out = rockdem(&[
            "study",
            "--config",
            f.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(2), "{body}");
        assert!(
            text(&out.stderr).contains(needle),
            "{body}: {}",
            text(&out.stderr)
        );
        assert!(!dir.exists(), "nothing written for a bad study");
    }
    let file = tmp.path().join("afile");
    fs::write(&file, b"x").unwrap();
    let out = rockdem(&[
        "study",
        "--preset",
        "smoke",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("not a directory"));
}

#[test]
fn plan_run_case_and_slurm_script() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    let d = dir.to_str().unwrap();
    let out = rockdem(&["study", "plan", d, "--preset", "smoke"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let cases = fs::read_to_string(dir.join("cases.csv")).unwrap();
    assert_eq!(cases.lines().filter(|l| !l.starts_with('#')).count(), 17);
    let out = rockdem(&["study", "run-case", d, "--index", "3"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(dir.join("runs/c001-r1/summary.json").is_file());
    let out = rockdem(&["study", "run-case", d, "--index", "99"]);
    assert_eq!(out.status.code(), Some(2));
    // one task per friction group by default, per case when asked
    let groups = fs::read_to_string(dir.join("groups.csv")).unwrap();
    assert_eq!(groups.lines().filter(|l| !l.starts_with('#')).count(), 9);
    assert!(groups.contains("\n0,c000-r0;c001-r0\n"), "{groups}");
    let out = rockdem(&["study", "slurm", d, "--max-parallel", "4"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let script = fs::read_to_string(dir.join("study.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-7%4"), "{script}");
    assert!(script.contains("study run-group") && script.contains("$SLURM_ARRAY_TASK_ID"));
    let out = rockdem(&["study", "slurm", d, "--per", "case", "--max-parallel", "4"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let script = fs::read_to_string(dir.join("study.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-15%4"), "{script}");
    assert!(script.contains("study run-case") && script.contains("$SLURM_ARRAY_TASK_ID"));
    let out = rockdem(&["study", "run-group", d, "--index", "8"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("--index = 8: must be below the number of groups, 8"),
        "{}",
        text(&out.stderr)
    );
    let out = rockdem(&["study", "report", d]);
    assert!(
        text(&out.stdout).contains("1 runs aggregated, 15 missing"),
        "{}",
        text(&out.stdout)
    );
}

/// A SLURM task of `slurm --per group` runs a friction group with the sharing of
/// the local study, and gets what its cases give run one by one from their
/// packings (`run-case`): the same curves byte for byte and the same summaries
/// but for the wall time and the branch record.
#[test]
fn a_group_task_gives_what_its_cases_give_one_by_one() {
    let tmp = tempfile::tempdir().unwrap();
    let (grouped, single) = (tmp.path().join("g"), tmp.path().join("c"));
    let (g, c) = (grouped.to_str().unwrap(), single.to_str().unwrap());
    for d in [g, c] {
        let out = rockdem(&["study", "plan", d, "--preset", "smoke"]);
        assert!(out.status.success(), "{}", text(&out.stderr));
    }
    // group 0 is c000-r0 and c001-r0, case indices 0 and 2 (realization fastest)
    let out = rockdem(&["study", "run-group", g, "--index", "0"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("group 0 (c000-r0, c001-r0) done"));
    for index in ["0", "2"] {
        let out = rockdem(&["study", "run-case", c, "--index", index]);
        assert!(out.status.success(), "{}", text(&out.stderr));
    }
    let summary = |dir: &Path, case: &str| -> serde_json::Value {
        let path = dir.join("runs").join(case).join("summary.json");
        let mut v: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap();
        let o = v.as_object_mut().unwrap();
        o.remove("wall_seconds");
        o.remove("branch");
        v
    };
    for case in ["c000-r0", "c001-r0"] {
        let curve = |dir: &Path| fs::read(dir.join("runs").join(case).join("curve.csv")).unwrap();
        assert!(curve(&grouped) == curve(&single), "{case}: curves differ");
        assert_eq!(summary(&grouped, case), summary(&single, case), "{case}");
    }
    // and the second continued from the first
    let continued: serde_json::Value = serde_json::from_str(
        &fs::read_to_string(grouped.join("runs/c001-r0/summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(continued["branch"]["from"], "c000-r0");
}

#[test]
fn the_paper_preset_numbers_its_cases_the_same_in_the_run_and_in_its_directory() {
    // `rockdem study --preset paper` runs the cases of the built-in spec; `report`,
    // `run-case` and a resumed study read the spec back from DIR/study.toml. Both
    // must give case c076 = (k_t/k_n, d_crit/a_max, mu) = (1, 0.07, 0): the built-in
    // order of the varied keys (k_t, d_crit, mu; the last fastest) must survive
    // the file, whose keys a plain TOML table would sort.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("p");
    let out = rockdem(&["study", "plan", dir.to_str().unwrap(), "--preset", "paper"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let cases = fs::read_to_string(dir.join("cases.csv")).unwrap();
    let mut lines = cases.lines().filter(|l| !l.starts_with('#'));
    assert_eq!(
        lines.next().unwrap(),
        "index,case,contact.kt_ratio,contact.dcrit_ratio,contact.mu,realization,seed"
    );
    let row = lines.find(|l| l.contains(",c076-r0,")).unwrap();
    // 76 = 4 * (4 * 4) + 3 * 4 + 0, realization 0, seed 1
    assert_eq!(row, "380,c076-r0,1,0.07,0,0,1");
    // and the directory is accepted by a study of the same preset (no "different study")
    let spec = fs::read_to_string(dir.join("study.toml")).unwrap();
    let kt = spec.find("\"contact.kt_ratio\"").unwrap();
    let dcrit = spec.find("\"contact.dcrit_ratio\"").unwrap();
    assert!(kt < dcrit, "{spec}");
}

#[test]
fn a_run_that_fails_is_recorded_and_the_study_goes_on() {
    // The second speed drives the platen 5 km per second into the sample: its
    // discs overlap by half a radius within a few steps and the health check
    // stops the run. The study records the diagnosis, finishes the other runs,
    // aggregates them, and exits with 3; a rerun does not try the failed run again.
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("s.toml");
    fs::write(
        &spec,
        "realizations = 1\n[base.sample]\nparticles = 300\nwidth = 350.0\nheight = 700.0\n\
         [vary]\n\"loading.platen_velocity\" = [1.0, 5000.0]\n",
    )
    .unwrap();
    let dir = tmp.path().join("d");
    let args = [
        "study",
        "--config",
        spec.to_str().unwrap(),
        "--jobs",
        "2",
        "--out",
        dir.to_str().unwrap(),
    ];
    for attempt in 0..2 {
        let out = rockdem(&args);
        assert_eq!(
            out.status.code(),
            Some(EXIT_RUN_FAILED),
            "attempt {attempt}"
        );
        assert!(
            text(&out.stdout).contains("1 runs aggregated, 1 failed, 0 missing"),
            "{}",
            text(&out.stdout)
        );
        let err = text(&out.stderr);
        assert!(
            err.contains("c001-r0")
                && err.contains("overlaps")
                && err.contains("1 of 2 runs failed"),
            "{err}"
        );
    }
    let record = fs::read_to_string(dir.join("runs/c001-r0.failed.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&record).unwrap();
    assert!(v["error"]
        .as_str()
        .unwrap()
        .contains("unstable during load"));
    assert!(v["config"]
        .as_str()
        .unwrap()
        .contains("platen_velocity = 5000.0"));
    assert!(dir.join("runs/c000-r0/summary.json").is_file());
    let rows = results_without_wall(&dir);
    assert_eq!(rows.len(), 2, "header + the one run that worked");

    // as a SLURM group task, the failing case is recorded the same way and the
    // task fails with 3, naming the group's runs
    let planned = tmp.path().join("planned");
    let p = planned.to_str().unwrap();
    let out = rockdem(&["study", "plan", p, "--config", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let out = rockdem(&["study", "run-group", p, "--index", "1"]);
    assert_eq!(
        out.status.code(),
        Some(EXIT_RUN_FAILED),
        "{}",
        text(&out.stderr)
    );
    assert!(
        text(&out.stderr).contains("group 1: 1 of its runs (c001-r0) failed"),
        "{}",
        text(&out.stderr)
    );
    let task_record = fs::read_to_string(planned.join("runs/c001-r0.failed.json")).unwrap();
    assert_eq!(task_record, record);

    // a damaged failure record is named before anything runs, and deleting it
    // as told reruns the case to the same record
    let failed = dir.join("runs/c001-r0.failed.json");
    fs::write(&failed, &record[..record.len() / 2]).unwrap();
    for command in [
        args.to_vec(),
        vec!["study", "report", dir.to_str().unwrap()],
    ] {
        let out = rockdem(&command);
        assert_eq!(out.status.code(), Some(2), "{command:?}");
        let err = text(&out.stderr);
        assert!(
            err.contains("c001-r0.failed.json")
                && err.contains("corrupt")
                && err.contains("delete it"),
            "{err}"
        );
    }
    fs::remove_file(&failed).unwrap();
    let out = rockdem(&args);
    assert_eq!(out.status.code(), Some(EXIT_RUN_FAILED));
    assert_eq!(fs::read_to_string(&failed).unwrap(), record);
    assert_eq!(results_without_wall(&dir), rows);
}
