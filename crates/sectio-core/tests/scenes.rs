//! Scene files: the shipped scenes load; bad files give errors that name the field, the
//! value and what is allowed, at the right line, and never panic. The paper's Figure 12 is
//! reproduced and measured. A whole scene with cuts is bit-identical on 1 and 2 threads.

use std::path::{Path, PathBuf};

use sectio_core::pieces::PieceMetrics;
use sectio_core::scene::{Scene, SceneError};

fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes")
}

fn parse(text: &str) -> Result<Scene, SceneError> {
    Scene::parse(text, Path::new("test.toml"), "test")
}

const GOOD: &str = r#"
[object]
size = [0.2, 0.1, 0.1]
step = 0.05

[[blades]]
name = "knife"
a = [-0.2, 0.2, 0.0]
b = [0.2, 0.2, 0.0]
d = [0.0, 0.5, 0.0]
width = 0.05
step = 0.01
"#;

#[test]
fn shipped_scenes_load() {
    for name in ["default", "paper-rigid", "paper-soft", "paper-very-soft"] {
        let scene = Scene::load(&scenes_dir().join(format!("{name}.toml")))
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(!scene.blades.is_empty(), "{name}");
    }
    assert!(parse(GOOD).is_ok());
}

/// Replace `from` by `to` in the good scene and expect an error naming `field` on `line`.
fn bad(from: &str, to: &str, field: &str, line: usize, words: &[&str]) {
    let text = GOOD.replacen(from, to, 1);
    assert_ne!(text, GOOD, "the replacement of {from:?} must apply");
    let e = parse(&text).expect_err(&format!("{field} should be refused"));
    let msg = e.to_string();
    assert_eq!(e.field, field, "{msg}");
    assert_eq!(e.line, line, "{msg}");
    for w in words {
        assert!(msg.contains(w), "message {msg:?} should contain {w:?}");
    }
}

#[test]
fn bad_values_name_the_field_the_value_and_the_range() {
    bad(
        "step = 0.05",
        "step = -0.05",
        "object.step",
        4,
        &["-0.05", "> 0"],
    );
    bad(
        "size = [0.2, 0.1, 0.1]",
        "size = [0.23, 0.1, 0.1]",
        "object.size",
        3,
        &["0.23", "not a whole multiple", "0.2", "0.25"],
    );
    bad(
        "width = 0.05",
        "width = 0.005",
        "blades[0].step",
        12,
        &["0 < Δs < width"],
    );
    bad(
        "d = [0.0, 0.5, 0.0]",
        "d = [0.1, 0.2, 0.0]",
        "blades[0].d",
        10,
        &["lies on the line"],
    );
    bad(
        "b = [0.2, 0.2, 0.0]",
        "b = [-0.2, 0.2, 0.0]",
        "blades[0].b",
        9,
        &["coincide"],
    );
    bad(
        "step = 0.05\n",
        "step = 0.05\n[solver]\ndt = 0.5\n",
        "solver.dt",
        6,
        &["0.5", "<= 0.1"],
    );
    bad(
        "step = 0.05\n",
        "step = 0.05\n[solver]\nintegrator = \"rk4\"\n",
        "solver.integrator",
        6,
        &["rk4", "symplectic-euler"],
    );
    bad(
        "step = 0.05\n",
        "step = 0.05\n[material]\npreset = \"jelly\"\n",
        "material.preset",
        6,
        &["jelly", "very-soft"],
    );
    bad(
        "step = 0.05\n",
        "step = 0.05\n[material]\nstructural = { stiffness = -3.0 }\n",
        "material.structural.stiffness",
        6,
        &["-3", ">= 0"],
    );
    bad(
        "step = 0.05\n",
        "step = 0.05\n[world]\nrestitution = 1.5\n",
        "world.restitution",
        6,
        &["1.5", "<= 1"],
    );
    bad(
        "step = 0.05\n",
        "step = 0.05\n[solver]\nbackend = \"tpu\"\n",
        "solver.backend",
        6,
        &["tpu", "\"cpu\"", "\"gpu\"", "\"auto\""],
    );
    bad(
        "step = 0.05\n",
        "step = 0.05\n[solver]\nsubsteps = 0\n",
        "solver.substeps",
        6,
        &["0", "1 to 1000"],
    );
}

#[test]
fn unknown_keys_and_wrong_types_are_errors_with_a_position() {
    let e = parse(&GOOD.replace("step = 0.05\n", "step = 0.05\ncolour = \"red\"\n"))
        .expect_err("unknown key");
    assert_eq!(e.field, "object.colour");
    assert_eq!(e.line, 5);
    assert!(e.to_string().contains("unknown field"), "{e}");
    let e = parse(&GOOD.replace("step = 0.05\n", "step = \"small\"\n")).expect_err("wrong type");
    assert_eq!(e.line, 4, "{e}");
    let e = parse("[object]\nstep = 0.1\n").expect_err("missing size");
    assert_eq!(e.field, "object.size", "{e}");
}

#[test]
fn actions_must_refer_to_a_blade_and_do_one_thing() {
    let with = |a: &str| format!("{GOOD}\n[[actions]]\n{a}\n");
    let e = parse(&with("at = 0.1\nblade = \"spoon\"\ncut = 0.1")).expect_err("unknown blade");
    assert_eq!(e.field, "actions[0].blade");
    assert!(e.to_string().contains("knife"), "{e}");
    let e = parse(&with(
        "at = 0.1\nblade = \"knife\"\ncut = 0.1\nretract = 0.1",
    ))
    .expect_err("two things");
    assert_eq!(e.field, "actions[0].at");
    let e = parse(&with("at = 0.1\nblade = \"knife\"\ncut = 0.1\nstep = 0.2")).expect_err("Δs ≥ w");
    assert_eq!(e.field, "actions[0].step");
    assert!(
        parse(&with(
            "at = 0.1\nblade = \"knife\"\ncut = 0.1\nstep = 0.02\nevery = 3"
        ))
        .is_ok()
    );
    let e = parse(&with(
        "at = 0.1\nblade = \"knife\"\na = [0, 0, 0]\nb = [0, 0, 0]\nd = [0, 1, 0]",
    ))
    .expect_err("degenerate reposition");
    assert_eq!(e.field, "actions[0].a");
    assert!(e.to_string().contains("coincide"), "{e}");
}

#[test]
fn an_action_may_name_a_blade_preset_without_declaring_it() {
    let scene = parse(
        "[object]\nsize = [0.2, 0.1, 0.1]\nstep = 0.05\n\n[[actions]]\nat = 0.5\nblade = \"above-diagonal\"\ncut = 0.3\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(scene.blades.len(), 1);
    assert_eq!(scene.blades[0].name, "above-diagonal");
    assert_eq!(scene.blades[0].blade.width(), 0.1);
    assert_eq!(scene.actions.len(), 1);
}

#[test]
fn garbage_never_panics() {
    let samples = [
        "",
        "[",
        "[[object]]",
        "object = 3",
        "[object]\nsize = [1, 2]\nstep = 0.1",
        "[object]\nsize = [1e300, 1, 1]\nstep = 1e-300",
        "[object]\nsize = [0.1, 0.1, 0.1]\nstep = nan",
        "[object]\nsize = [-1, 1, 1]\nstep = 0.5",
        "[object]\nsize = [100, 100, 100]\nstep = 0.01",
        "\u{0}\u{1}binary",
        "[object]\nsize = [1,1,1]\nstep = 0.5\n[[blades]]\nname = \"x\"",
    ];
    for s in samples {
        assert!(parse(s).is_err(), "{s:?} should be refused");
    }
}

fn run_scene(name: &str, threads: usize) -> (Vec<PieceMetrics>, sectio_core::State) {
    run_scene_cut_at(name, threads, None)
}

/// Run a shipped scene to its duration; `cut_at` moves its one cutting action to that time.
fn run_scene_cut_at(
    name: &str,
    threads: usize,
    cut_at: Option<f64>,
) -> (Vec<PieceMetrics>, sectio_core::State) {
    let path = scenes_dir().join(format!("{name}.toml"));
    let mut scene = Scene::load(&path).unwrap_or_else(|e| panic!("{e}"));
    if let Some(t) = cut_at {
        assert_eq!(scene.actions.len(), 1, "{name}: one action");
        scene.actions[0].at = t;
    }
    let mut sim = scene.simulation(Some(threads)).expect("pool");
    let dt = f64::from(scene.params.solver.dt);
    let steps = (scene
        .output
        .duration
        .expect("the paper scenes give a duration")
        / dt)
        .round() as u64;
    for _ in 0..steps {
        sim.step().expect("finite");
    }
    assert!(sim.state.is_finite());
    assert!(
        sim.state
            .pos
            .iter()
            .all(|p| sim.params.world.room.contains(p))
    );
    (sim.piece_metrics(), sim.state)
}

#[test]
fn the_paper_s_figure_12() {
    check_figure_12(None);
}

/// Figure 12's claims on three runs: two pieces each; rigid keeps its shape and place;
/// shape error strictly ordered; the very soft pieces lose their shape.
fn check_figure_12(cut_at: Option<f64>) {
    let rigid = run_scene_cut_at("paper-rigid", 2, cut_at).0;
    let soft = run_scene_cut_at("paper-soft", 2, cut_at).0;
    let very = run_scene_cut_at("paper-very-soft", 2, cut_at).0;
    for (name, p) in [("rigid", &rigid), ("soft", &soft), ("very-soft", &very)] {
        eprintln!("cut at {cut_at:?}: {name}: {p:?}");
        assert_eq!(p.len(), 2, "{name}: {p:?}");
    }
    let worst =
        |p: &[PieceMetrics], f: fn(&PieceMetrics) -> f64| p.iter().map(f).fold(0.0, f64::max);
    let least = |p: &[PieceMetrics], f: fn(&PieceMetrics) -> f64| {
        p.iter().map(f).fold(f64::INFINITY, f64::min)
    };
    // Rigid: two pieces that keep their shape and their position.
    assert!(worst(&rigid, |m| m.shape_error) < 0.02);
    assert!(worst(&rigid, |m| m.centroid_shift) < 0.02);
    // Shape error strictly ordered, very soft loses its shape.
    assert!(worst(&rigid, |m| m.shape_error) < least(&soft, |m| m.shape_error));
    assert!(worst(&soft, |m| m.shape_error) < least(&very, |m| m.shape_error));
    assert!(least(&very, |m| m.shape_error) > 0.1);
    // Soft pieces move more than rigid ones.
    assert!(least(&soft, |m| m.centroid_shift) > worst(&rigid, |m| m.centroid_shift));
}

#[test]
fn the_paper_s_figure_12_cut_after_settling() {
    check_figure_12(Some(1.0));
}

#[test]
fn a_scene_with_cuts_is_bit_identical_on_one_and_two_threads() {
    let (m1, s1) = run_scene("paper-soft", 1);
    let (m2, s2) = run_scene("paper-soft", 2);
    assert_eq!(s1.alive, s2.alive);
    assert_eq!(s1.piece, s2.piece);
    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&s1.pos.x), bits(&s2.pos.x));
    assert_eq!(bits(&s1.pos.y), bits(&s2.pos.y));
    assert_eq!(bits(&s1.vel.z), bits(&s2.vel.z));
    assert_eq!(m1, m2);
}
