//! The blade API that scripted actions and the viewer share, on a running simulation:
//! strokes forward cut, strokes back and repositioning never do, Δs is checked, re-aiming
//! changes the direction, and scripted strokes advance one Δs per `every` steps or at a
//! speed in simulated time, whatever the step.

use glam::Vec3;
use sectio_core::scene::Scene;
use sectio_core::sim::{MAX_MOVES_PER_STEP, Pace, SimError, Stroke};

const SCENE: &str = r#"
[object]
size = [0.2, 0.1, 0.1]
step = 0.025

[world]
gravity = [0.0, 0.0, 0.0]

[[blades]]
name = "knife"
a = [-0.2, 0.15, 0.0]
b = [0.2, 0.15, 0.0]
d = [0.0, 0.5, 0.0]
width = 0.05
step = 0.01
"#;

fn scene(extra: &str) -> Scene {
    Scene::parse(
        &format!("{SCENE}{extra}"),
        std::path::Path::new("api.toml"),
        "api",
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn forward_cuts_backward_and_repositioning_do_not() {
    let mut sim = scene("").simulation(Some(1)).expect("pool");
    let before = sim.spring_counts().total();
    // Back up, move somewhere else and come back: nothing is cut.
    assert_eq!(sim.move_blade(0, -0.1).expect("blade 0").springs_cut, 0);
    sim.reposition_blade(
        0,
        Vec3::new(-0.2, 0.5, 0.0),
        Vec3::new(0.2, 0.5, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    )
    .expect("valid");
    assert_eq!(sim.spring_counts().total(), before);
    // The edge lies along x in the plane z = 0, above the box, and moves down: a stroke
    // through the whole height splits the box in two.
    let report = sim.move_blade(0, 0.6).expect("blade 0");
    assert!(report.springs_cut > 0);
    assert_eq!(sim.spring_counts().total(), before - report.springs_cut);
    assert_eq!(sim.pieces().len(), 2);
    // Steps of at most Δs: 0.6 m at Δs = 0.01 m.
    assert_eq!(sim.totals.blade_moves, 10 + 60);
}

#[test]
fn ds_is_checked_and_aim_turns_the_blade() {
    let mut sim = scene("").simulation(Some(1)).expect("pool");
    assert!(
        matches!(sim.set_blade_ds(0, 0.05), Err(SimError::Blade(_))),
        "Δs = w is refused"
    );
    assert!(matches!(
        sim.set_blade_ds(0, -0.01),
        Err(SimError::Blade(_))
    ));
    assert!(sim.set_blade_ds(0, 0.02).is_ok());
    assert!(matches!(
        sim.move_blade(3, 0.1),
        Err(SimError::NoBlade(3, 1))
    ));
    // A D on the edge's line gives no direction and is refused; a D beside the edge turns
    // the blade to point at it.
    assert!(sim.aim_blade(0, Vec3::new(1.0, 0.15, 0.0)).is_err());
    sim.aim_blade(0, Vec3::new(0.0, 0.15, 1.0))
        .expect("valid aim");
    assert!((sim.blades[0].blade.direction() - Vec3::Z).length() < 1e-6);
}

#[test]
fn scripted_strokes_take_one_blade_move_every_k_steps() {
    let mut sim = scene("\n[[actions]]\nat = 0.0\nblade = \"knife\"\ncut = 0.3\nevery = 3\n")
        .simulation(Some(1))
        .expect("pool");
    for _ in 0..30 {
        sim.step().expect("finite");
    }
    // 30 steps, one blade move every 3 starting with the first: 10 blade moves of 0.01 m.
    assert_eq!(sim.totals.blade_moves, 10);
    assert!((sim.blades[0].blade.travel() - 0.1).abs() < 1e-6);
    assert!(sim.stroke_in_progress());
    for _ in 0..60 {
        sim.step().expect("finite");
    }
    assert!(!sim.stroke_in_progress());
    assert!((sim.blades[0].blade.travel() - 0.3).abs() < 1e-5);
    assert_eq!(sim.pieces().len(), 2);
    assert!(sim.action_errors.is_empty());
}

/// The blade's travel after each of `steps` steps of `sim`.
fn travels(sim: &mut sectio_core::sim::Simulation, steps: usize) -> Vec<f32> {
    (0..steps)
        .map(|_| {
            sim.step().expect("finite");
            sim.blades[0].blade.travel()
        })
        .collect()
}

#[test]
fn a_speed_of_ds_per_k_steps_moves_on_the_steps_every_k_does() {
    let dt = scene("").params.solver.dt;
    let every = scene("\n[[actions]]\nat = 0.0\nblade = \"knife\"\ncut = 0.3\nevery = 3\n");
    let speed = 0.01 / (3.0 * dt);
    let by_speed = scene(&format!(
        "\n[[actions]]\nat = 0.0\nblade = \"knife\"\ncut = 0.3\nspeed = {speed}\n"
    ));
    assert_eq!(by_speed.actions[0].pace, Pace::Speed(speed));
    // The conversion `sectio bench --realtime` makes gives that same speed.
    assert_eq!(every.actions_at_speed(), by_speed.actions);
    let a = travels(&mut every.simulation(Some(1)).expect("pool"), 100);
    let b = travels(&mut by_speed.simulation(Some(1)).expect("pool"), 100);
    assert_eq!(a, b);
}

/// At a large step a stroke makes several moves in one step, so its blade keeps its
/// speed in simulated time: the same stroke under the explicit step and VBD's 1/60 s.
#[test]
fn a_stroke_at_a_speed_keeps_it_whatever_the_step() {
    let action = "\n[[actions]]\nat = 0.0\nblade = \"knife\"\ncut = 0.3\nspeed = 0.5\n";
    for solver in ["", "\n[solver]\nintegrator = \"vbd\"\ndt = 0.016666667\n"] {
        let mut sim = scene(&format!("{solver}{action}"))
            .simulation(Some(1))
            .expect("pool");
        let dt = sim.params.solver.dt;
        let steps = (0.2 / dt).round() as usize;
        let travel = *travels(&mut sim, steps).last().expect("steps");
        // 0.5 m/s for 0.2 s, the first Δs = 0.01 m at once: 0.1 m, within one move.
        assert!(
            (travel - 0.11).abs() <= 0.01 + 1e-5,
            "dt {dt}: travel {travel} after {steps} steps"
        );
        while sim.stroke_in_progress() {
            sim.step().expect("finite");
        }
        assert!((sim.blades[0].blade.travel() - 0.3).abs() < 1e-5);
        assert_eq!(sim.pieces().len(), 2, "dt {dt}");
        assert!(sim.action_errors.is_empty(), "{:?}", sim.action_errors);
    }
}

/// A stroke's Δs is the one its start sees, whatever order the scene lists its actions
/// in: here the new Δs of 0.02 m comes first in time and last in the file.
#[test]
fn a_pace_reads_the_ds_its_stroke_starts_with() {
    let actions = "\n[[actions]]\nat = 0.5\nblade = \"knife\"\ncut = 0.3\nevery = 3\n[[actions]]\nat = 0.5\nblade = \"knife\"\ncut = 0.3\nspeed = 200.0\n[[actions]]\nat = 0.0\nblade = \"knife\"\naim = [0.0, 0.5, 0.0]\nstep = 0.02\n";
    // At 1/60 s, 200 m/s is 334 moves of 0.01 m a step (refused), 167 of 0.02 m.
    let s = scene(&format!(
        "\n[solver]\nintegrator = \"vbd\"\ndt = 0.016666667\n{actions}"
    ));
    let speeds = s.action_speeds();
    assert_eq!(speeds[0], 0.02 / (3.0 * s.params.solver.dt));
    assert_eq!(speeds[1], 200.0);
}

#[test]
fn a_pace_is_steps_or_a_speed_a_step_can_hold() {
    let err = |extra: &str| {
        Scene::parse(
            &format!("{SCENE}\n[[actions]]\nat = 0.0\nblade = \"knife\"\ncut = 0.3\n{extra}\n"),
            std::path::Path::new("api.toml"),
            "api",
        )
        .expect_err(extra)
        .to_string()
    };
    let both = err("every = 2\nspeed = 1.0");
    assert!(
        both.contains("actions[0].speed") && both.contains("not both"),
        "{both}"
    );
    let zero = err("speed = 0.0");
    assert!(
        zero.contains("actions[0].speed") && zero.contains("value 0"),
        "{zero}"
    );
    // At VBD's 1/60 s, 200 m/s in moves of 0.01 m is 334 moves a step.
    let fast = err("speed = 200.0\n[solver]\nintegrator = \"vbd\"\ndt = 0.016666667");
    assert!(
        fast.contains("actions[0].speed") && fast.contains("334 blade moves"),
        "{fast}"
    );
    // The API refuses what a scene would.
    let mut sim = scene("\n[solver]\nintegrator = \"vbd\"\ndt = 0.016666667")
        .simulation(Some(1))
        .expect("pool");
    assert!(matches!(
        sim.start_stroke(Stroke::cut_through(0).at_speed(200.0)),
        Err(SimError::TooFast { .. })
    ));
    assert!(matches!(
        sim.start_stroke(Stroke::cut_through(0).at_speed(f32::NAN)),
        Err(SimError::Speed(_))
    ));
    let most = MAX_MOVES_PER_STEP * 0.01 / sim.params.solver.dt;
    sim.start_stroke(Stroke::cut_through(0).at_speed(0.99 * most))
        .expect("just under the most");
    sim.step().expect("finite");
    assert!(sim.totals.blade_moves <= MAX_MOVES_PER_STEP as u64 + 1);
}

/// The stroke API the viewer's C and V keys use: a cut that stops by itself once the
/// blade is through, a back-off that runs until stopped.
#[test]
fn a_stroke_until_through_stops_once_the_blade_has_passed_every_particle() {
    let mut sim = scene("").simulation(Some(1)).expect("pool");
    sim.start_stroke(Stroke::cut_through(0).every(2))
        .expect("blade 0");
    assert!(sim.start_stroke(Stroke::cut_through(5)).is_err());
    let mut steps = 0;
    while sim.stroke(0).is_some() {
        sim.step().expect("finite");
        steps += 1;
        assert!(steps < 1000, "the stroke never ended");
    }
    assert!(sim.blade_through(0));
    assert_eq!(sim.pieces().len(), 2);
    // The edge starts 0.15 m above the floor the box stands on and the blade is 0.05 m
    // wide: its back passes the bottom after 0.2 m, at one Δs = 0.01 m every two steps.
    let travel = sim.blades[0].blade.travel();
    assert!((0.2..0.21).contains(&travel), "travel {travel}");
    assert!((39..=42).contains(&steps), "{steps} steps");
    // Backing off runs until stopped, and a stopped blade stays where it is.
    sim.start_stroke(Stroke::retract_until_stopped(0))
        .expect("blade 0");
    for _ in 0..5 {
        sim.step().expect("finite");
    }
    sim.stop_stroke(0);
    let stopped = sim.blades[0].blade.travel();
    assert!((stopped - (travel - 0.05)).abs() < 1e-5, "{stopped}");
    sim.step().expect("finite");
    assert_eq!(sim.blades[0].blade.travel(), stopped);
    assert!(sim.strokes().is_empty());
}
