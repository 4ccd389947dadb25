//! The `sectio` command line end to end: a headless run writes its summary and frames, and
//! bad input is a clear error with exit code 2, never a panic.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::TempDir;

fn sectio() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sectio"))
}

fn scene(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../scenes")
        .join(name)
}

/// `springs_cut` of each algorithm in a `bench --cut --json` line.
fn springs_cut_by_algorithm(v: &serde_json::Value) -> Vec<u64> {
    v["algorithms"]
        .as_array()
        .expect("algorithms")
        .iter()
        .map(|a| a["springs_cut"].as_u64().expect("count"))
        .collect()
}

fn temp_dir(tag: &str) -> TempDir {
    TempDir::fresh(&format!("sectio-cli-{tag}"))
}

/// A fresh temporary folder holding one scene file `name` of `text`: (folder, file).
fn scene_in_temp_dir(tag: &str, name: &str, text: &str) -> (TempDir, PathBuf) {
    let dir = temp_dir(tag);
    std::fs::create_dir_all(&dir).expect("a folder");
    let file = dir.join(name);
    std::fs::write(&file, text).expect("a scene");
    (dir, file)
}

#[test]
fn run_writes_a_summary_and_paraview_frames() {
    let out = temp_dir("run");
    let status = sectio()
        .arg("run")
        .arg(scene("oblique-cut.toml"))
        .args([
            "--steps",
            "1500",
            "--frames-every",
            "500",
            "--threads",
            "2",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("runs");
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["particles"], 11 * 17 * 9);
    assert_eq!(summary["steps"], 1500);
    assert_eq!(summary["finite"], true);
    assert_eq!(summary["inside_room"], true);
    for key in ["structural", "shear", "bend"] {
        assert!(summary["springs"][key].as_u64().expect("count") > 0);
    }
    for key in ["sim_time_s", "wall_time_s", "max_speed", "kinetic_energy"] {
        assert!(summary[key].is_number(), "{key}");
    }
    // The stroke starts at 1 s (step 800 at dt = 1.25 ms) and ends by step 1280.
    let pieces = summary["pieces"].as_array().expect("pieces");
    assert_eq!(pieces.len(), 2, "{pieces:?}");
    for p in pieces {
        for key in ["particles", "centroid_shift", "rotation_deg", "shape_error"] {
            assert!(p[key].is_number(), "{key}");
        }
    }
    let pvd = std::fs::read_to_string(out.join("frames.pvd")).expect("pvd");
    assert_eq!(
        pvd.matches("<DataSet").count(),
        4,
        "frames at 0, 500, 1000, 1500"
    );
    let vtu = std::fs::read(out.join("frames/001500.vtu")).expect("vtu");
    let head = String::from_utf8_lossy(&vtu[..vtu.len().min(3000)]);
    for needle in [
        "UnstructuredGrid",
        "Name=\"velocity\"",
        "Name=\"piece\"",
        "Name=\"kind\"",
        "NumberOfPoints=\"1683\"",
    ] {
        assert!(head.contains(needle), "{needle}");
    }
}

#[test]
fn info_prints_the_derived_lattice() {
    let o = sectio()
        .arg("info")
        .arg(scene("paper-rigid.toml"))
        .output()
        .expect("runs");
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("N = 11 × 17 × 9 = 1683"), "{text}");
    assert!(text.contains("stable h"), "{text}");
    // The paper's stroke, paced in steps, and the speed that gives at the scene's dt.
    assert!(
        text.contains("cuts 0.45 m, one Δs every 5 step(s): 5 m/s at dt = 0.0002 s"),
        "{text}"
    );
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let dir = temp_dir("bad");
    std::fs::create_dir_all(&dir).expect("dir");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[object]\nsize = [0.3, 0.1, 0.1]\nstep = 0.07\n").expect("write");
    let o = sectio().arg("run").arg(&bad).output().expect("runs");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.toml:2:1: object.size"), "{err}");
    assert!(err.contains("nearest valid sizes"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let o = sectio()
        .arg("run")
        .arg(dir.join("missing.toml"))
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot read"));
    let o = sectio()
        .arg("run")
        .arg(scene("default.toml"))
        .args(["--cut", "laser"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("laser"));
    let o = sectio()
        .args(["bench", "--size", "1"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    for args in [
        &["run", "--backend", "quantum"][..],
        &["bench", "--backend", "quantum"][..],
    ] {
        let mut c = sectio();
        c.arg(args[0]);
        if args[0] == "run" {
            c.arg(scene("default.toml"));
        }
        let o = c.args(&args[1..]).output().expect("runs");
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("--backend quantum") && err.contains("\"auto\""),
            "{err}"
        );
    }
}

#[test]
fn bench_reports_json() {
    let o = sectio()
        .args([
            "bench", "--size", "12", "--steps", "2", "--reps", "1", "--json",
        ])
        .output()
        .expect("runs");
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["particles"], 12 * 12 * 12);
    assert!(v["particle_steps_per_s"].as_f64().expect("rate") > 0.0);
    let o = sectio()
        .args(["bench", "--size", "12", "--cut", "--json"])
        .output()
        .expect("runs");
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let cut = springs_cut_by_algorithm(&v);
    assert_eq!(cut.len(), 3);
    assert_eq!(
        cut[0], cut[1],
        "brute and bounding volume cut the same springs"
    );
    assert!(cut[2] > 0);
}

#[test]
fn threads_size_the_loading_too() {
    // Three, more or fewer than this machine's cores: the flag, not the machine, decides.
    for threads in ["1", "3"] {
        let o = sectio()
            .args([
                "bench",
                "--shapes",
                "--size",
                "12",
                "--triangles",
                "500",
                "--steps",
                "2",
                "--reps",
                "1",
                "--threads",
                threads,
                "--json",
            ])
            .output()
            .expect("runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
        assert_eq!(v["voxelise_threads"].to_string(), threads);
        assert!(v["engine"].as_str().expect("engine").contains(threads));
    }
}

/// Whether `--backend gpu` has an adapter here; with `SECTIO_REQUIRE_GPU=1` it must.
fn gpu_available() -> bool {
    let o = sectio()
        .args(["info", "--adapters"])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(text.contains("--backend auto picks"), "{text}");
    let found = text.contains("--backend gpu  picks gpu:");
    if !found {
        assert!(
            std::env::var("SECTIO_REQUIRE_GPU").as_deref() != Ok("1"),
            "SECTIO_REQUIRE_GPU=1 but no adapter: {text}"
        );
        eprintln!("skipping: no GPU adapter ({text})");
    }
    found
}

fn summary_of(scene_path: &Path, backend: &str, steps: &str) -> serde_json::Value {
    let name = scene_path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("scene");
    let out = temp_dir(&format!("{backend}-{name}"));
    let o = sectio()
        .arg("run")
        .arg(scene_path)
        .args(["--steps", steps, "--backend", backend, "--out"])
        .arg(&out)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
        .expect("json")
}

#[test]
fn the_gpu_backend_runs_the_paper_cut_like_the_cpu() {
    if !gpu_available() {
        return;
    }
    // The paper's soft box cut early (t = 0.02 s to 0.11 s), before the two engines'
    // states drift apart in their last bits, and a little after.
    let dir = temp_dir("early-cut");
    std::fs::create_dir_all(&dir).expect("dir");
    let text = std::fs::read_to_string(scene("paper-soft.toml")).expect("scene");
    let early = dir.join("paper-soft-early.toml");
    std::fs::write(&early, text.replace("at = 1.0 ", "at = 0.02")).expect("write");
    let gpu = summary_of(&early, "gpu", "700");
    let cpu = summary_of(&early, "cpu", "700");
    assert!(
        gpu["engine"].as_str().expect("engine").starts_with("gpu"),
        "{gpu}"
    );
    assert!(
        cpu["engine"].as_str().expect("engine").starts_with("cpu"),
        "{cpu}"
    );
    assert_eq!(gpu["springs"], cpu["springs"]);
    assert_eq!(gpu["cuts"], cpu["cuts"]);
    assert_eq!(gpu["pieces"].as_array().map(Vec::len), Some(2));
    for (g, c) in gpu["pieces"]
        .as_array()
        .expect("pieces")
        .iter()
        .zip(cpu["pieces"].as_array().expect("pieces"))
    {
        assert_eq!(g["particles"], c["particles"]);
        let (gs, cs) = (g["centroid_shift"].as_f64(), c["centroid_shift"].as_f64());
        let (gs, cs) = (gs.expect("shift"), cs.expect("shift"));
        assert!((gs - cs).abs() < 1e-4, "centroid shift {gs} vs {cs}");
    }
    assert_eq!(gpu["finite"], true);
    assert_eq!(gpu["inside_room"], true);
}

#[test]
fn the_gpu_bench_reports_json() {
    if !gpu_available() {
        return;
    }
    let o = sectio()
        .args([
            "bench",
            "--backend",
            "gpu",
            "--size",
            "10,12",
            "--steps",
            "3",
            "--reps",
            "1",
            "--json",
        ])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[1]["particles"], 12 * 12 * 12);
    assert!(
        lines[0]["engine"]
            .as_str()
            .expect("engine")
            .starts_with("gpu")
    );
    let o = sectio()
        .args([
            "bench",
            "--backend",
            "gpu",
            "--size",
            "12",
            "--cut",
            "--json",
        ])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let cut = springs_cut_by_algorithm(&v);
    assert_eq!(
        cut[0], cut[1],
        "brute and bounding volume cut the same springs"
    );
    assert!(cut[2] > 0);
}

#[test]
fn png_every_renders_pictures_of_the_run() {
    if !gpu_available() {
        return;
    }
    let out = temp_dir("png");
    let o = sectio()
        .arg("run")
        .arg(scene("default.toml"))
        .args([
            "--steps",
            "3000",
            "--png-every",
            "1500",
            "--png-size",
            "320x200",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for name in ["000000.png", "001500.png", "003000.png"] {
        let f = std::fs::File::open(out.join("png").join(name)).expect(name);
        let mut reader = png::Decoder::new(std::io::BufReader::new(f))
            .read_info()
            .expect("png");
        let mut buf = vec![0; reader.output_buffer_size().expect("size")];
        let info = reader.next_frame(&mut buf).expect("pixels");
        assert_eq!((info.width, info.height), (320, 200), "{name}");
        // Not blank: the floor's two tiles, the walls and the shaded faces of the object,
        // none of them filling the picture.
        let mut colours: Vec<&[u8]> = buf.chunks(4).collect();
        colours.sort_unstable();
        let mut runs: Vec<usize> = colours.chunk_by(|a, b| a == b).map(<[_]>::len).collect();
        runs.sort_unstable();
        let commonest = runs.last().copied().unwrap_or(0) as f64 / (320.0 * 200.0);
        assert!(runs.len() >= 8, "{name}: only {} colours", runs.len());
        assert!(
            commonest < 0.8,
            "{name}: one colour covers {commonest:.2} of it"
        );
    }
    let o = sectio()
        .arg("run")
        .arg(scene("default.toml"))
        .args(["--steps", "10", "--png-every", "5", "--png-size", "wide"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("WIDTHxHEIGHT"));
}

/// Regression (issue 9): with `--threads 1` or `3` the summary said "2 thread(s)" (the
/// engine's own pool, nested inside the simulation's, reported the global count).
#[test]
fn issue_9_the_summary_names_the_threads_the_run_used() {
    for threads in ["1", "3"] {
        let out = temp_dir(&format!("threads-{threads}"));
        let o = sectio()
            .arg("run")
            .arg(scene("default.toml"))
            .args([
                "--steps",
                "10",
                "--backend",
                "cpu",
                "--threads",
                threads,
                "--out",
            ])
            .arg(&out)
            .output()
            .expect("runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("summary.json")).expect("summary"),
        )
        .expect("json");
        assert_eq!(v["engine"], format!("cpu, {threads} thread(s)"));
    }
}

/// Regression (issue 9): `--threads 1025` was taken although scenes stop at 1024; the
/// flags now check the scene fields' ranges.
#[test]
fn issue_9_flags_have_the_ranges_of_their_scene_fields() {
    for (flag, value, field) in [
        ("--threads", "1025", "solver.threads"),
        ("--threads", "0", "solver.threads"),
        ("--duration", "1e300", "output.duration"),
        ("--steps", "0", "output.steps"),
        ("--frames-every", "0", "output.frames_every"),
    ] {
        let out = temp_dir("flags");
        let o = sectio()
            .arg("run")
            .arg(scene("default.toml"))
            .args([flag, value, "--out"])
            .arg(&out)
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag} {value}: {err}");
        assert!(
            err.contains(flag)
                && err.contains(value)
                && err.contains(field)
                && err.contains("allowed"),
            "{flag} {value}: {err}"
        );
    }
}

/// A copy of a shipped scene with some lines replaced.
fn variant(tag: &str, base: &str, edits: &[(&str, &str)]) -> (TempDir, PathBuf) {
    let mut text = std::fs::read_to_string(scene(base)).expect("scene");
    for (from, to) in edits {
        assert!(text.contains(from), "{from}");
        text = text.replacen(from, to, 1);
    }
    let dir = temp_dir(tag);
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join(format!("{tag}.toml"));
    std::fs::write(&path, text).expect("write");
    (dir, path)
}

#[test]
fn the_summary_names_the_solver_and_its_sweeps() {
    let (_dir, path) = variant(
        "summary-vbd",
        "paper-soft.toml",
        &[(
            "integrator = \"symplectic-euler\"\ndt = 2e-4",
            "integrator = \"vbd\"\ndt = 0.01\niterations = 7",
        )],
    );
    let out = path.with_extension("out");
    let o = sectio()
        .arg("run")
        .arg(&path)
        .args(["--steps", "5", "--backend", "cpu", "--out"])
        .arg(&out)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(v["integrator"], "vbd");
    assert_eq!(v["iterations"], 7);
    assert_eq!(v["substeps"], 1);
    assert!((v["dt_s"].as_f64().expect("dt") - 0.01).abs() < 1e-9);
    let explicit = summary_of(&scene("paper-soft.toml"), "cpu", "3");
    assert!(
        explicit["iterations"].is_null(),
        "{}",
        explicit["iterations"]
    );
}

/// Regression (issue 10): these runs blew up and were reported as successes (exit 0,
/// `error: null`), some with `max_speed: null`. They must stop with an error that says
/// what grew, and the summary must hold the last good state's numbers.
#[test]
fn issue_10_unstable_runs_are_errors_with_finite_summaries() {
    for (tag, edits) in [
        (
            "rigid-dt-0.09",
            vec![
                ("preset = \"soft\"", "preset = \"rigid\""),
                ("dt = 2e-4", "dt = 0.09"),
            ],
        ),
        ("soft-dt-0.1", vec![("dt = 2e-4", "dt = 0.1")]),
        (
            "modulus-1e12",
            vec![("preset = \"soft\"", "youngs_modulus = 1e12")],
        ),
        (
            "rigid-dt-0.01",
            vec![
                ("preset = \"soft\"", "preset = \"rigid\""),
                ("dt = 2e-4", "dt = 0.01"),
            ],
        ),
        (
            "rigid-paper-dt-1e-3",
            vec![
                ("preset = \"soft\"", "preset = \"rigid\""),
                ("dt = 2e-4", "dt = 1e-3"),
                (
                    "integrator = \"symplectic-euler\"",
                    "integrator = \"paper\"",
                ),
            ],
        ),
    ] {
        let (_dir, path) = variant(tag, "paper-soft.toml", &edits);
        let out = path.with_extension("out");
        let o = sectio()
            .arg("run")
            .arg(&path)
            .args(["--steps", "3000", "--backend", "cpu", "--out"])
            .arg(&out)
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{tag}: {err}");
        assert!(
            err.contains("blew up") && err.contains("lower dt"),
            "{tag}: {err}"
        );
        assert!(
            err.contains("outside the stability estimate"),
            "{tag}: the warning: {err}"
        );
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("summary.json")).expect("summary"),
        )
        .expect("json");
        assert!(
            v["error"].as_str().is_some_and(|e| e.contains("blew up")),
            "{tag}"
        );
        assert_eq!(v["finite"], true, "{tag}");
        for key in ["max_speed", "kinetic_energy"] {
            assert!(
                v[key].as_f64().is_some_and(f64::is_finite),
                "{tag}: {key} = {}",
                v[key]
            );
        }
        // The last good state is physical: nothing near the speeds of the blow-up.
        assert!(v["max_speed"].as_f64().unwrap_or(f64::MAX) < 200.0, "{tag}");
        let strict = sectio()
            .arg("run")
            .arg(&path)
            .args(["--strict", "--out"])
            .arg(&out)
            .output()
            .expect("runs");
        assert_eq!(strict.status.code(), Some(2), "{tag}: --strict refuses it");
    }
}

/// Regression (issue 10): `--duration 1e-30` ran one step, `bench --steps 2^64-1` ran
/// forever, `bench --frames 0` printed 0.0 frames/s, and `view` without a display printed
/// a path from the build machine's crate cache.
#[test]
fn issue_10_command_lines_that_cannot_mean_anything_are_refused() {
    let refuse = |args: &[&str], needle: &str| {
        let o = sectio()
            .args(args)
            .env_remove("DISPLAY")
            .env_remove("WAYLAND_DISPLAY")
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains(".cargo/registry"), "{args:?}: {err}");
    };
    let default = scene("default.toml");
    let default = default.to_str().expect("utf-8 path");
    refuse(
        &[
            "run",
            default,
            "--duration",
            "1e-30",
            "--out",
            "/nonexistent/x",
        ],
        "shorter than one step",
    );
    refuse(&["bench", "--steps", "18446744073709551615"], "--steps");
    refuse(
        &["bench", "--frames", "0", "--render", "64x64"],
        "--frames 0",
    );
    refuse(&["view", default], "needs a display");
    // A flag of another mode did nothing, silently.
    refuse(&["bench", "--triangles", "5000"], "--shapes");
    refuse(&["bench", "--particles", "5000"], "--realtime");
    refuse(&["run", default, "--png-size", "320x200"], "--png-every");
}

/// `sectio ARGS` with its `closed` stream ("stdout" or "stderr") closed by its reader
/// before anything is written.
fn with_closed(args: &[impl AsRef<std::ffi::OsStr>], closed: &str) -> std::process::Output {
    let mut child = sectio()
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("starts");
    match closed {
        "stdout" => drop(child.stdout.take()),
        _ => drop(child.stderr.take()),
    }
    child.wait_with_output().expect("ends")
}

/// Regression (the project's promise): `sectio info … | head` panicked on the broken pipe.
#[test]
fn a_reader_that_goes_away_is_not_a_panic() {
    for args in [
        vec![
            "info".to_string(),
            scene("default.toml").display().to_string(),
        ],
        vec![
            "bench".into(),
            "--size".into(),
            "8".into(),
            "--steps".into(),
            "2".into(),
        ],
    ] {
        let o = with_closed(&args, "stdout");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(o.status.success(), "{args:?}: {:?} {err}", o.status);
    }
    // A run that fails still says so, though its closing line had no reader (it exited 0
    // on that line and its error was never printed), and a closed standard error is not a
    // panic (exit status 101) either.
    let (dir, blows_up) = scene_in_temp_dir(
        "gone",
        "blows-up.toml",
        "[object]\nsize = [0.1, 0.1, 0.1]\nstep = 0.02\n[solver]\ndt = 0.01\n[output]\nduration = 0.5\n",
    );
    let missing = dir.join("missing.toml");
    for (args, closed, status) in [
        (
            vec!["run", path(&blows_up), "--out", path(&dir)],
            "stdout",
            1,
        ),
        (
            vec!["run", path(&blows_up), "--out", path(&dir)],
            "stderr",
            1,
        ),
        (vec!["info", path(&missing)], "stderr", 2),
    ] {
        let o = with_closed(&args, closed);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(
            o.status.code(),
            Some(status),
            "{args:?}, {closed} closed: {err}"
        );
        if closed == "stdout" {
            assert!(err.contains("error: the simulation blew up"), "{err}");
        }
    }
}

fn path(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// `sectio run --surface-every` writes a PolyData series, and `sectio export` the surface at
/// a moment in each format, each with the pieces and the cut faces.
#[test]
fn issue_14_surfaces_go_out_as_vtp_series_and_meshes() {
    let out = temp_dir("surfaces");
    let run = sectio()
        .arg("run")
        .arg(scene("oblique-cut.toml"))
        .args(["--steps", "1320", "--surface-every", "660", "--out"])
        .arg(&out)
        .output()
        .expect("sectio runs");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let pvd = std::fs::read_to_string(out.join("surfaces.pvd")).expect("surfaces.pvd");
    for step in ["000000", "000660", "001320"] {
        let file = format!("surfaces/{step}.vtp");
        assert!(pvd.contains(&file), "{pvd}");
        let vtp = std::fs::read(out.join(&file)).expect("a surface");
        let head = String::from_utf8_lossy(&vtp[..vtp.len().min(2000)]).to_string();
        assert!(head.contains("type=\"PolyData\""), "{head}");
        assert!(
            head.contains("Name=\"piece\"") && head.contains("Name=\"cut_face\""),
            "{head}"
        );
    }
    // The cut is through by t = 1.65 s: the last surface has cut faces, the first none.
    let polys = |step: &str| {
        let vtp = std::fs::read(out.join(format!("surfaces/{step}.vtp"))).expect("vtp");
        let head = String::from_utf8_lossy(&vtp[..2000.min(vtp.len())]).to_string();
        let at = head.find("NumberOfPolys=\"").expect("polys") + "NumberOfPolys=\"".len();
        head[at..]
            .split('"')
            .next()
            .expect("count")
            .parse::<u64>()
            .expect("a number")
    };
    assert!(polys("001320") > polys("000000"));

    for (ext, magic) in [
        ("glb", &b"glTF"[..]),
        ("ply", &b"ply\n"[..]),
        ("obj", &b"# sectio"[..]),
        ("vtp", &b"<?xml"[..]),
    ] {
        let file = out.join(format!("cut.{ext}"));
        let bytes = exported("oblique-cut.toml", "1.65", &file);
        assert_eq!(&bytes[..magic.len()], magic, "{ext}");
        let text = String::from_utf8_lossy(&bytes);
        match ext {
            "glb" => assert!(text.contains("\"piece 0\"") && text.contains("\"piece 1\"")),
            "ply" => assert!(
                text.contains("property uint piece") && text.contains("property uchar cut_face")
            ),
            "obj" => assert!(
                text.contains("o piece_0")
                    && text.contains("o piece_1")
                    && text.contains("g cut_face")
            ),
            _ => assert!(text.contains("Name=\"cut_face\"")),
        }
    }
    // Bad requests are clear errors.
    for (args, says) in [
        (vec!["--at", "1", "--out", "x.stl"], "--format"),
        (
            vec!["--at", "1", "--format", "stl", "--out", "x.obj"],
            "--format stl",
        ),
        (vec!["--at", "-1", "--out", "x.obj"], "--at"),
    ] {
        let o = sectio()
            .arg("export")
            .arg(scene("oblique-cut.toml"))
            .args(&args)
            .output()
            .expect("sectio runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains(says) && !err.contains("panicked"),
            "{args:?}: {err}"
        );
    }
}

/// `sectio export` of the shipped scene `name` at time `at` to `file`, which it reads back.
fn exported(name: &str, at: &str, file: &Path) -> Vec<u8> {
    let o = sectio()
        .arg("export")
        .arg(scene(name))
        .args(["--at", at, "--out"])
        .arg(file)
        .output()
        .expect("sectio runs");
    assert!(
        o.status.success(),
        "{name} to {}: {}",
        file.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    std::fs::read(file).expect("the export")
}

/// Per piece, the directed edges of its triangles that lack exactly one triangle the
/// other way round (none: the piece's surface is closed and consistently oriented), and
/// its number of connected regions through shared points.
fn open_edges_and_regions(triangles: &[([u32; 3], u32)]) -> Vec<(u32, usize, usize)> {
    use std::collections::{BTreeMap, HashMap};
    let mut pieces: BTreeMap<u32, Vec<[u32; 3]>> = BTreeMap::new();
    for &(t, p) in triangles {
        pieces.entry(p).or_default().push(t);
    }
    pieces
        .into_iter()
        .map(|(piece, tris)| {
            let mut count: HashMap<(u32, u32), usize> = HashMap::new();
            let mut parent: HashMap<u32, u32> = HashMap::new();
            fn root(parent: &mut HashMap<u32, u32>, mut a: u32) -> u32 {
                while let Some(&p) = parent.get(&a).filter(|&&p| p != a) {
                    a = p;
                }
                a
            }
            for t in &tris {
                for e in 0..3 {
                    let (a, b) = (t[e], t[(e + 1) % 3]);
                    *count.entry((a, b)).or_default() += 1;
                    parent.entry(a).or_insert(a);
                    parent.entry(b).or_insert(b);
                    let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                    parent.insert(ra, rb);
                }
            }
            let open = count
                .iter()
                .filter(|&(&(a, b), &n)| n != 1 || count.get(&(b, a)) != Some(&1))
                .count();
            let points: Vec<u32> = parent.keys().copied().collect();
            let regions = points
                .iter()
                .filter(|&&a| root(&mut parent, a) == a)
                .count();
            (piece, open, regions)
        })
        .collect()
}

/// The exported OBJ, PLY and VTP hold each point of the surface once: read as their
/// readers read them (no merging of coincident points), each piece is one closed region,
/// on a box (its sides meet at edges), a cut box and a cut shape (the cut's rim).
#[test]
fn exported_surfaces_are_closed_as_written() {
    use ply_rs_bw::ply::{DefaultElement, Property};
    let out = temp_dir("closed-exports");
    std::fs::create_dir_all(&out).expect("a folder");
    for (name, at, pieces) in [
        ("default.toml", "0.5", 1),
        ("oblique-cut.toml", "1.65", 2),
        ("sphere-cut.toml", "1.2", 2),
    ] {
        let export = |ext: &str| exported(name, at, &out.join(format!("{name}.{ext}")));
        // OBJ: `o piece_N`, then faces `f point//normal ...`, numbered from 1.
        let obj = String::from_utf8(export("obj")).expect("text");
        let mut piece = u32::MAX;
        let mut triangles = Vec::new();
        let mut normals_used = std::collections::HashSet::new();
        for line in obj.lines() {
            if let Some(p) = line.strip_prefix("o piece_") {
                piece = p.parse().expect("a piece number");
            } else if let Some(f) = line.strip_prefix("f ") {
                let corners: Vec<(u32, u32)> = f
                    .split(' ')
                    .map(|c| {
                        let (v, n) = c.split_once("//").expect("point//normal");
                        (v.parse().expect("a point"), n.parse().expect("a normal"))
                    })
                    .collect();
                assert_eq!(corners.len(), 3, "{line}");
                normals_used.extend(corners.iter().map(|c| c.1));
                triangles.push(([corners[0].0, corners[1].0, corners[2].0], piece));
            }
        }
        let obj_points = obj.lines().filter(|l| l.starts_with("v ")).count();
        let obj_normals = obj.lines().filter(|l| l.starts_with("vn ")).count();
        // Crisp seams: more normals than points (a vertex per smoothing group).
        assert!(
            obj_normals > obj_points,
            "{name}: {obj_normals} normals, {obj_points} points"
        );
        assert_eq!(normals_used.len(), obj_normals, "{name}");
        let obj_regions = open_edges_and_regions(&triangles);
        assert_eq!(obj_regions.len(), pieces, "{name}: {obj_regions:?}");
        assert!(
            obj_regions
                .iter()
                .all(|&(_, open, regions)| open == 0 && regions == 1),
            "{name} obj: {obj_regions:?}"
        );

        // PLY: the same points, the same triangles.
        let ply = ply_rs_bw::parser::Parser::<DefaultElement>::new()
            .read_ply(&mut export("ply").as_slice())
            .expect("a PLY");
        let ply_points = ply.payload["vertex"].len();
        assert_eq!(ply_points, obj_points, "{name}");
        let ply_triangles: Vec<([u32; 3], u32)> = ply.payload["face"]
            .iter()
            .map(|f| {
                let Some(Property::ListInt(v)) = f.get("vertex_indices") else {
                    panic!("vertex_indices: {f:?}")
                };
                let Some(Property::UInt(p)) = f.get("piece") else {
                    panic!("piece: {f:?}")
                };
                ([v[0] as u32, v[1] as u32, v[2] as u32], *p)
            })
            .collect();
        let ply_regions = open_edges_and_regions(&ply_triangles);
        assert_eq!(ply_regions, obj_regions, "{name}");

        // VTP: as many points (the arrays are compressed; their count is in the header).
        let vtp = String::from_utf8_lossy(&export("vtp")).to_string();
        assert!(
            vtp.contains(&format!("NumberOfPoints=\"{obj_points}\"")),
            "{name}: {}",
            &vtp[..400]
        );
    }
}

#[test]
fn the_realtime_bench_scales_a_scene_and_compares_the_solvers() {
    let o = sectio()
        .args(["bench", "--realtime"])
        .arg(scene("paper-soft.toml"))
        .args(["--particles", "3000", "--seconds", "0.05", "--json"])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    assert_eq!(rows.len(), 2, "one row per integrator");
    for (row, integrator) in rows.iter().zip(["symplectic-euler", "vbd"]) {
        assert_eq!(row["bench"], "realtime");
        assert_eq!(row["integrator"], integrator);
        let sweeps = (integrator == "vbd").then_some(10);
        assert_eq!(row["iterations"].as_u64(), sweeps, "{integrator}");
        let particles = row["particles"].as_u64().expect("particles");
        assert!(
            (2400..=3600).contains(&particles),
            "{particles} particles for 3000"
        );
        let simulated = row["simulated_s"].as_f64().expect("simulated");
        let wall = row["wall_s"].as_f64().expect("wall");
        let factor = row["realtime_factor"].as_f64().expect("factor");
        assert!(simulated >= 0.05 && (factor - simulated / wall).abs() < 1e-9 * factor.max(1.0));
        assert!(row["engine"].as_str().expect("engine").starts_with("cpu"));
    }
    assert!((rows[1]["dt_s"].as_f64().expect("dt") - 1.0 / 60.0).abs() < 1e-6);
    // Bad input is named.
    let o = sectio()
        .args(["bench", "--realtime"])
        .arg(scene("paper-soft.toml"))
        .args(["--integrators", "rk4"])
        .output()
        .expect("runs");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--integrators") && err.contains("rk4"),
        "{err}"
    );
    // A stroke the large step cannot hold is refused for that solver, saying which.
    let (_dir, fast) = scene_in_temp_dir(
        "realtime-fast",
        "fast.toml",
        "[object]\nsize = [0.2, 0.1, 0.1]\nstep = 0.025\n[[blades]]\nname = \"k\"\na = [-0.2, 0.15, 0.0]\nb = [0.2, 0.15, 0.0]\nd = [0.0, 0.5, 0.0]\nstep = 0.001\n[[actions]]\nat = 0.0\nblade = \"k\"\ncut = 0.3\nspeed = 20.0\n",
    );
    let o = sectio()
        .args(["bench", "--realtime"])
        .arg(&fast)
        .args(["--seconds", "0.05"])
        .output()
        .expect("runs");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("under vbd") && err.contains("334 blade moves") && !err.contains("panicked"),
        "{err}"
    );
}

/// A rerun into the same folder replaces the earlier run's series (ParaView opens a folder
/// of numbered files as one), keeps the user's own files there, and a `.gltf` is text.
#[test]
fn a_rerun_replaces_the_earlier_series_and_gltf_is_text() {
    let out = temp_dir("rerun");
    let run = |steps: &str| {
        let o = sectio()
            .arg("run")
            .arg(scene("default.toml"))
            .args([
                "--steps",
                steps,
                "--frames-every",
                "10",
                "--surface-every",
                "10",
                "--out",
            ])
            .arg(&out)
            .output()
            .expect("run");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    run("40");
    std::fs::write(out.join("frames/notes.txt"), "mine").expect("notes");
    let said = run("10");
    assert!(said.contains("removed 5 vtu file(s)"), "{said}");
    let names = |dir: &str| {
        let mut v: Vec<String> = std::fs::read_dir(out.join(dir))
            .expect("dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().to_string())
            .collect();
        v.sort();
        v
    };
    assert_eq!(names("frames"), ["000000.vtu", "000010.vtu", "notes.txt"]);
    assert_eq!(names("surfaces"), ["000000.vtp", "000010.vtp"]);
    let gltf = out.join("cut.gltf");
    let o = sectio()
        .arg("export")
        .arg(scene("default.toml"))
        .args(["--quiet", "--at", "0.01", "--out"])
        .arg(&gltf)
        .output()
        .expect("export");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        o.stdout.is_empty() && o.stderr.is_empty(),
        "--quiet says nothing"
    );
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&gltf).expect("gltf")).expect("a JSON glTF");
    let uri = doc["buffers"][0]["uri"].as_str().expect("uri");
    assert!(uri.starts_with("data:application/octet-stream;base64,"));
    // Nothing left behind beside it by the all-or-nothing write.
    assert!(!names(".").iter().any(|n| n.ends_with(".part")));
}

/// Ctrl+C (SIGINT) one second into a long `sectio run`: it stops and its summary says
/// "interrupted"; started with SIGINT ignored (as a script's background job is), it keeps
/// ignoring it and runs on.
#[cfg(target_os = "linux")]
#[test]
fn ctrl_c_stops_a_run_unless_the_run_was_started_ignoring_it() {
    use std::time::{Duration, Instant};
    let out = temp_dir("ctrl-c");
    let start = |ignoring: bool| {
        let dir = out.join(if ignoring { "ignoring" } else { "plain" });
        // `exec` keeps the shell's process id. Plain, through GNU `timeout`, which passes
        // the signal on: it handles SIGINT, so sectio starts with it at its default even
        // where this test itself was started ignoring it (a shell cannot undo that).
        let prefix = if ignoring {
            "trap '' INT; exec"
        } else {
            "exec timeout 300"
        };
        let command = format!(
            "{prefix} \"$0\" run \"$1\" --duration 600 --out \"$2\" --frames-every 1000000000"
        );
        let child = Command::new("sh")
            .args(["-c", &command, env!("CARGO_BIN_EXE_sectio")])
            .arg(scene("paper-soft.toml"))
            .arg(&dir)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("sh runs");
        (child, dir)
    };
    let interrupt = |child: &std::process::Child| {
        let sent = Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status()
            .expect("kill runs");
        assert!(sent.success());
    };
    let exited_within = |child: &mut std::process::Child, limit: Duration| {
        let t = Instant::now();
        while t.elapsed() < limit {
            if let Some(status) = child.try_wait().expect("wait") {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    };
    for ignoring in [false, true] {
        let (mut child, dir) = start(ignoring);
        std::thread::sleep(Duration::from_secs(1));
        interrupt(&child);
        let status = exited_within(
            &mut child,
            Duration::from_secs(if ignoring { 3 } else { 60 }),
        );
        if ignoring {
            assert!(
                status.is_none(),
                "a run ignoring SIGINT stopped: {status:?}"
            );
            let _ = child.kill();
            let _ = child.wait();
            continue;
        }
        let status = status.expect("an interrupted run ends");
        let stderr = child
            .stderr
            .take()
            .map(|mut e| {
                let mut s = String::new();
                let _ = std::io::Read::read_to_string(&mut e, &mut s);
                s
            })
            .unwrap_or_default();
        assert!(stderr.contains("interrupted"), "{stderr}");
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("summary.json")).expect("summary written"),
        )
        .expect("summary is JSON");
        assert_eq!(summary["error"], "interrupted", "{summary} ({status})");
    }
}
