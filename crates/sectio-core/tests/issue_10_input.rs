//! Regression tests for issue 10 ("No panic, no silent nonsense"): each case is one that a
//! hostile-user run found giving a panic, a wrong field, no position or silent nonsense.
//! Every case must fail with the field the user wrote, its line and column, and a message
//! that says what is allowed.

use std::path::Path;

use sectio_core::scene::{Scene, SceneError};

fn parse(text: &str) -> Result<Scene, SceneError> {
    Scene::parse(text, Path::new("x.toml"), "x")
}

const OBJECT: &str = "[object]\nsize = [0.3, 0.1, 0.1]\n";

/// (scene text, the field, line, column, words the message must hold)
fn check(text: &str, field: &str, line: usize, column: usize, words: &[&str]) {
    let e = parse(text).expect_err(text);
    assert_eq!(
        (e.field.as_str(), e.line, e.column),
        (field, line, column),
        "{text}\n→ {e}"
    );
    for w in words {
        assert!(e.message.contains(w), "{text}\n→ {e}\nlacks {w:?}");
    }
}

#[test]
fn lattices_too_big_for_memory_or_integers_are_refused_before_counting() {
    // step = 1e-20: the per-axis count wrapped and the step panicked ("min > max").
    check(
        &format!("{OBJECT}step = 1.0e-20\n"),
        "object.size",
        2,
        1,
        &["3e19 spacings", "particles allowed"],
    );
    // The count's product overflowed and `info` printed N = 4611686018427387905 × 4 × 1 = 4.
    check(
        "[object]\nsize = [4.0, 2.6e-18, 0.0]\nstep = 8.67e-19\n",
        "object.size",
        2,
        1,
        &["particles allowed"],
    );
}

#[test]
fn values_finite_in_f64_but_not_in_f32_name_their_field() {
    let world = |line: &str| format!("{OBJECT}step = 0.05\n[world]\n{line}\n");
    check(
        &world("wind = [1e300, 0, 0]"),
        "world.wind",
        5,
        1,
        &["32-bit"],
    );
    check(
        &world("gravity = [0, -1e39, 0]"),
        "world.gravity",
        5,
        1,
        &["32-bit"],
    );
    check(
        &world("room = { min = [-1e39, 0, -1], max = [1, 1, 1] }"),
        "world.room.min",
        5,
        10,
        &["32-bit"],
    );
    check(
        &format!("{OBJECT}step = 0.05\nmass = 1e300\n"),
        "object.mass",
        4,
        1,
        &["32-bit"],
    );
    check(
        &format!("{OBJECT}step = 0.05\n[solver]\ndt = 1e-50\n"),
        "solver.dt",
        5,
        1,
        &["32-bit"],
    );
}

#[test]
fn type_errors_datetimes_duplicate_and_empty_keys_name_the_field() {
    check(
        &format!("{OBJECT}step = \"0.025\"\n"),
        "object.step",
        3,
        8,
        &["string", "expected a number"],
    );
    check(
        &format!("world = true\n{OBJECT}step = 0.05\n"),
        "world",
        1,
        9,
        &["boolean", "expected a table"],
    );
    check(
        &format!("{OBJECT}step = 0.05\nstep = 0.1\n"),
        "object.step",
        4,
        1,
        &["duplicate key `step`"],
    );
    check(
        &format!("{OBJECT}step = 0.05\n\"\" = 1\n"),
        "object.\"\"",
        4,
        1,
        &["an empty key"],
    );
    let e = parse(&format!("{OBJECT}step = 1979-05-27T07:32:00Z\n")).expect_err("datetime");
    assert_eq!((e.field.as_str(), e.line), ("object.step", 3), "{e}");
    assert!(
        e.message.contains("date-time") && !e.message.contains("$__toml_private"),
        "{e}"
    );
}

#[test]
fn inline_tables_quoted_keys_and_pins_point_at_the_value_written() {
    // These pointed at the table header or at 1:1.
    check(
        &format!("{OBJECT}step = 0.05\npin = [{{ face = \"left\" }}, {{ face = \"lft\" }}]\n"),
        "object.pin[1].face",
        4,
        29,
        &["\"lft\"", "allowed"],
    );
    check(
        &format!("{OBJECT}step = 0.05\n[material]\n\"structural\" = {{ stiffness = -1.0 }}\n"),
        "material.structural.stiffness",
        5,
        18,
        &["-1", "allowed"],
    );
    check(
        "object = { size = [0.3, 0.1, 0.1], step = 0.07 }\n",
        "object.size",
        1,
        12,
        &["whole multiple"],
    );
}

#[test]
fn a_room_that_exactly_fits_is_accepted_and_a_degenerate_preset_names_the_preset() {
    let fits = format!(
        "{OBJECT}step = 0.05\norigin = [-0.15, 0.0, -0.05]\n[world]\nroom = {{ min = [-0.15, 0.0, -0.05], max = [0.15, 0.1, 0.05] }}\n"
    );
    assert!(parse(&fits).is_ok(), "{:?}", parse(&fits).err());
    check(
        "[object]\nsize = [0.0, 0.1, 0.0]\nstep = 0.05\n[[blades]]\nname = \"k\"\npreset = \"above-diagonal\"\n",
        "blades[0].preset",
        6,
        1,
        &["diagonal", "give a, b and d"],
    );
    // A bad D of a reposition named `actions[0].a`.
    check(
        &format!(
            "{OBJECT}step = 0.05\n[[blades]]\nname = \"k\"\na = [0, 1, 0]\nb = [1, 1, 0]\nd = [0, 2, 0]\n[[actions]]\nat = 0.1\nblade = \"k\"\na = [0, 1, 0]\nb = [1, 1, 0]\nd = [2, 1, 0]\n"
        ),
        "actions[0].d",
        14,
        1,
        &["line through A and B"],
    );
}

#[test]
fn files_that_are_not_scenes_are_refused_with_a_position() {
    let dir = std::env::temp_dir().join(format!("sectio-issue10-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let bad = dir.join("latin1.toml");
    std::fs::write(
        &bad,
        b"[object]\nsize = [0.3, 0.1, 0.1]\n# caf\xe9\nstep = 0.05\n",
    )
    .expect("write");
    let e = Scene::load(&bad).expect_err("not UTF-8");
    assert_eq!((e.line, e.column), (3, 6), "{e}");
    assert!(e.message.contains("UTF-8"), "{e}");
    // /dev/zero was read until memory ran out.
    if Path::new("/dev/zero").exists() {
        let e = Scene::load(Path::new("/dev/zero")).expect_err("endless");
        assert!(e.message.contains("larger than"), "{e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The second hostile-user run (23 December 2026): inputs that were accepted silently or
/// refused with a message pointing elsewhere.
#[test]
fn arrays_pins_auto_dt_outputs_and_blades_of_the_second_run() {
    let scene = |rest: &str| format!("[object]\nsize = [0.1, 0.1, 0.1]\nstep = 0.025\n{rest}");
    // A fourth item was ignored, even a string.
    check(
        "[object]\nsize = [0.1, 0.1, 0.1, 0.1]\nstep = 0.025\n",
        "object.size",
        2,
        8,
        &["length 4", "length 3"],
    );
    check(
        &scene("[world]\nwind = [1.0, 0.0, 0.0, 2.0]\n"),
        "world.wind",
        5,
        8,
        &["length 4"],
    );
    // A pin box upside down, or beside the object, held nothing without a word.
    check(
        &scene("pin = [{ min = [1, 1, 1], max = [-1, -1, -1] }]\n"),
        "object.pin[0].max",
        4,
        27,
        &["max[0] = -1", "min ≤ max"],
    );
    check(
        &scene("pin = [{ min = [5, 5, 5], max = [6, 6, 6] }]\n"),
        "object.pin[0]",
        4,
        8,
        &["holds no particle", "-0.05"],
    );
    // dt = "auto" reached 0 s (gravity overflowing) or 1e-31 s (a weightless particle),
    // and `export` and `bench` then never ended.
    check(
        &scene("[world]\ngravity = [0.0, -3e38, 0.0]\n[solver]\ndt = \"auto\"\n"),
        "solver.dt",
        7,
        1,
        &["\"auto\" gives 0", "1e-9"],
    );
    check(
        &scene("mass = 1e-30\n[solver]\ndt = \"auto\"\n"),
        "solver.dt",
        6,
        1,
        &["1.56", "1e-9"],
    );
    // Both lengths of a run: steps won silently.
    check(
        &scene("[output]\nduration = 1.0\nsteps = 10\n"),
        "output.steps",
        6,
        1,
        &["both given", "one of them"],
    );
    // A run shorter than one step passed `info` and failed in `run` without a position.
    check(
        &scene("[output]\nduration = 1e-9\n"),
        "output.duration",
        5,
        1,
        &["shorter than one step"],
    );
    // Two objects of one name.
    check(
        "[[objects]]\nname = \"a\"\nsize = [0.1, 0.1, 0.1]\nstep = 0.025\norigin = [0, 0, 0]\n\
         [[objects]]\nname = \"a\"\nsize = [0.1, 0.1, 0.1]\nstep = 0.025\norigin = [0.5, 0, 0]\n",
        "objects[1].name",
        7,
        1,
        &["already named \"a\""],
    );
    // A blade with a preset and its points; an action with a partial reposition.
    let blade = "[[blades]]\nname = \"k\"\npreset = \"above-diagonal\"\n";
    check(
        &scene(&format!(
            "{blade}a = [0, 0.2, 0]\nb = [0.1, 0.2, 0]\nd = [0, 1, 0]\n"
        )),
        "blades[0].preset",
        6,
        1,
        &["not both"],
    );
    check(
        &scene(&format!(
            "{blade}[[actions]]\nat = 0.1\nblade = \"k\"\na = [0, 0.2, 0]\n"
        )),
        "actions[0].a",
        10,
        1,
        &["`b`, `d` missing"],
    );
    // Blade points a millionth apart are not "coincident".
    check(
        &scene("[[blades]]\nname = \"k\"\na = [0, 0.2, 0]\nb = [1e-7, 0.2, 0]\nd = [0, 1, 0]\n"),
        "blades[0].b",
        7,
        1,
        &["apart", "at least"],
    );
    // An aim on the edge's line, where the scene says the edge is, failed only at run
    // time, silently.
    check(
        &scene(
            "[[blades]]\nname = \"k\"\na = [-0.2, 0.2, 0.0013]\nb = [0.2, 0.2, 0.0013]\nd = [0, 1, 0]\n\
             [[actions]]\nat = 0.05\nblade = \"k\"\naim = [0.0, 0.2, 0.0013]\n",
        ),
        "actions[0].aim",
        12,
        1,
        &["on the line through A and B"],
    );
}

/// A mesh thinner than one spacing: the cells it touched weighed 62 times its volume.
#[test]
fn a_mesh_thinner_than_a_cell_is_refused() {
    let path = std::env::temp_dir().join(format!("sectio-tiny-{}.obj", std::process::id()));
    let corners = (0..8).map(|c| [c & 1, (c >> 1) & 1, (c >> 2) & 1]);
    let mut obj: String = corners
        .map(|c| {
            format!(
                "v {} {} {}\n",
                c[0] as f64 * 1e-3,
                c[1] as f64 * 1e-3,
                c[2] as f64 * 1e-3
            )
        })
        .collect();
    for f in [
        [1, 3, 2],
        [2, 3, 4],
        [5, 6, 8],
        [5, 8, 7],
        [1, 2, 6],
        [1, 6, 5],
        [3, 7, 8],
        [3, 8, 4],
        [2, 4, 8],
        [2, 8, 6],
        [1, 5, 7],
        [1, 7, 3],
    ] {
        obj += &format!("f {} {} {}\n", f[0], f[1], f[2]);
    }
    std::fs::write(&path, obj).expect("obj");
    let text = format!(
        "[object]\nmesh = {:?}\nstep = 0.01\n",
        path.display().to_string()
    );
    check(
        &text,
        "object.mesh",
        2,
        1,
        &["thinner than one spacing", "0.001"],
    );
    let _ = std::fs::remove_file(&path);
}
