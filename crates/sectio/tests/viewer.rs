//! The real viewer, end to end, under Xvfb: scripted input selects a particle, drags the
//! object, defines a blade with three clicks and cuts it in two; the screenshot shows it.
//!
//! Needs `xvfb-run` and a Vulkan adapter (lavapipe in CI). Without them the test says so
//! and passes, unless `SECTIO_REQUIRE_GPU=1`, which makes their absence a failure.

use std::path::Path;
use std::process::{Command, Stdio};

mod common;
use common::TempDir;
use std::time::{Duration, Instant};

use glam::{Vec2, Vec3};
use sectio_render::Camera;

fn sectio() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sectio"))
}

fn required() -> bool {
    std::env::var("SECTIO_REQUIRE_GPU").as_deref() == Ok("1")
}

/// Whether the viewer can run here: Xvfb and an adapter.
fn can_run() -> bool {
    let xvfb = Command::new("xvfb-run")
        .arg("--help")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok();
    let adapter = sectio()
        .args(["info", "--adapters"])
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("--backend gpu  picks gpu:"));
    if xvfb && adapter {
        return true;
    }
    let why = format!("xvfb-run found: {xvfb}, a Vulkan adapter found: {adapter}");
    assert!(
        !required(),
        "SECTIO_REQUIRE_GPU=1 but the viewer cannot run: {why}"
    );
    eprintln!("skipping the viewer test: {why}");
    false
}

/// A directory of the test's own (tests run in parallel).
fn temp_dir(name: &str) -> TempDir {
    let d = TempDir::fresh(&format!("sectio-viewer-{name}"));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Run the viewer with a script; returns the dumped state.
fn run_viewer(dir: &Path, scene: &str, script: &str) -> serde_json::Value {
    std::fs::write(dir.join("box.toml"), scene).expect("scene");
    std::fs::write(dir.join("script.txt"), script).expect("script");
    let mut child = Command::new("xvfb-run")
        .current_dir(dir)
        .args(["-a", "-s", "-screen 0 1280x800x24"])
        .arg(env!("CARGO_BIN_EXE_sectio"))
        .arg("view")
        .arg(dir.join("box.toml"))
        .arg("--script")
        .arg(dir.join("script.txt"))
        .arg("--screenshot")
        .arg(dir.join("shot.png"))
        .arg("--dump-state")
        .arg(dir.join("state.json"))
        .args(["--quit-after-frames", "5000", "--window-size", "1280x800"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("xvfb-run starts");
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            let out = child.wait_with_output().expect("output");
            assert!(
                status.success(),
                "the viewer failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            break;
        }
        if started.elapsed() > Duration::from_secs(180) {
            let _ = child.kill();
            panic!("the viewer did not quit within 180 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let text =
        std::fs::read_to_string(dir.join("state.json")).expect("the viewer dumped its state");
    serde_json::from_str(&text).expect("json")
}

fn vec3(v: &serde_json::Value) -> Vec3 {
    let a: Vec<f32> = v
        .as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect();
    Vec3::new(a[0], a[1], a[2])
}

fn camera(v: &serde_json::Value) -> Camera {
    serde_json::from_value(v.clone()).expect("camera")
}

const SCENE: &str = r#"
[object]
size = [0.3, 0.15, 0.2]
step = 0.025
[material]
preset = "soft"
[world]
friction = 0.2
"#;

/// Window coordinates: the side panel takes the left 330 points, the object sits in the
/// middle of the rest. The first click waits 2 s, for the first frames of a window that
/// shares two cores with the other tests' windows and its own simulation. The blade is drawn from the front view (key 1), so its plane faces
/// the camera: A and B left and right above the object, D above them. The cut comes
/// before the drag: on the body at rest that plane lies between two lattice planes,
/// while a body the drag has turned meets it at an angle, where a soft body's particles
/// near the plane can be cut loose from both sides (see the closing note of issue 5).
/// Back in the corner view (key 0), the drag pulls one of the halves to the right. The cut
/// gets 5.5 s of wall time: at the blade's 0.1 m/s it needs about 3 s of simulated time,
/// and a window sharing two cores with other tests may run below real time.
/// Then E writes each piece's surface (binary glTF, the default format) into the current
/// directory.
const SCRIPT: &str = "
2.0 click 805 450
2.5 key 1
3.0 key B
3.5 click 420 200
4.0 click 1200 200
4.5 click 810 60
5.0 key C
10.5 key 0
11.0 press 805 450
11.3 move 830 450
11.5 move 900 450
11.7 move 1000 450
13.5 release 1000 450
13.8 key E
14.0 quit
";

#[test]
fn scripted_input_selects_drags_defines_a_blade_and_cuts() {
    if !can_run() {
        return;
    }
    let dir = temp_dir("scripted");
    let state = run_viewer(&dir, SCENE, SCRIPT);
    let context = serde_json::to_string_pretty(&state).unwrap_or_default();

    // A click selects the particle under it.
    let pick = &state["picks"][0];
    let particle = pick["particle"]
        .as_u64()
        .expect("a click picked a particle");
    assert_eq!(pick["selected"], true, "{context}");
    assert_eq!(
        state["selection"],
        serde_json::json!([particle]),
        "{context}"
    );
    let cam = camera(&pick["camera"]);
    let size = Vec2::from_array(serde_json::from_value(pick["view_size"].clone()).expect("size"));
    let pixel = Vec2::from_array(serde_json::from_value(pick["pixel"].clone()).expect("pixel"));
    let seen = cam
        .project(vec3(&pick["position"]), size)
        .expect("in front of the camera");
    assert!(
        seen.distance(pixel) < 20.0,
        "the picked particle is drawn at {seen}, the click was at {pixel}"
    );

    // A drag to the right on screen moves the object that way.
    let drag = &state["drags"][0];
    let (start, end) = (vec3(&drag["start"]), vec3(&drag["end"]));
    let (right, _, _) = camera(&drag["camera"]).basis();
    let moved = (end - start).dot(right);
    assert!(
        moved > 0.02,
        "the dragged particle moved {moved} m along the screen's right: {context}"
    );

    // Three clicks define a blade whose direction points up the screen (front view), and
    // cutting continuously through the object leaves two pieces.
    let blades = state["blades"].as_array().expect("blades");
    assert_eq!(blades.len(), 1, "{context}");
    assert!(
        vec3(&blades[0]["direction"]).dot(Vec3::Y) > 0.9,
        "{context}"
    );
    let pieces = state["pieces"].as_array().expect("pieces");
    assert_eq!(pieces.len(), 2, "{context}");
    for p in pieces {
        assert!(
            p["particles"].as_u64().expect("count") > 819 / 5,
            "{context}"
        );
    }

    // E wrote each piece's surface as binary glTF into the current directory.
    let exported = state["exported"].as_array().expect("exported");
    assert_eq!(exported.len(), 1, "{context}");
    let file = dir.join(exported[0].as_str().expect("a path"));
    let glb = std::fs::read(&file).expect("the exported surface");
    assert_eq!(&glb[..4], b"glTF", "{}", file.display());
    let text = String::from_utf8_lossy(&glb);
    assert!(
        text.contains("\"piece 0\"") && text.contains("cut face"),
        "{}",
        file.display()
    );

    // The screenshot is the whole window and is not blank.
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(dir.join("shot.png")).expect("screenshot"),
    ));
    let mut reader = decoder.read_info().expect("png");
    let mut buf = vec![0; reader.output_buffer_size().expect("size")];
    let info = reader.next_frame(&mut buf).expect("pixels");
    assert_eq!((info.width, info.height), (1280, 800));
    let mut colours: Vec<&[u8]> = buf.chunks(4).collect();
    colours.sort_unstable();
    colours.dedup();
    assert!(
        colours.len() > 200,
        "only {} colours: blank?",
        colours.len()
    );
}

#[test]
fn bad_view_arguments_are_clear_errors() {
    let dir = temp_dir("bad-arguments");
    let script = dir.join("bad.txt");
    std::fs::write(&script, "1.0 jump 3 4\n").expect("write");
    let o = sectio()
        .args(["view", "--script"])
        .arg(&script)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("line 1") && err.contains("jump"), "{err}");
    let o = sectio()
        .args(["view", "--window-size", "huge"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("WIDTHxHEIGHT"));
}

/// The default scene waits for the user: nothing is cut until C, which cuts at the Blade
/// panel's pace (0.1 m/s) and says when the cut is through and into how many pieces.
#[test]
fn the_default_scene_waits_for_c_and_says_when_the_cut_is_through() {
    if !can_run() {
        return;
    }
    let dir = temp_dir("default");
    let scene = include_str!("../../../scenes/default.toml");
    // 3 s untouched, then C; the stroke needs 0.215 m at 0.1 m/s of simulated time.
    let waited = run_viewer(&dir, scene, "3.0 quit\n");
    assert_eq!(
        waited["pieces"].as_array().map(Vec::len),
        Some(1),
        "{waited}"
    );
    assert_eq!(
        waited["blades"][0]["travel"].as_f64(),
        Some(0.0),
        "{waited}"
    );
    let cut = run_viewer(&dir, scene, "1.0 move 800 400\n1.2 key C\n14.0 quit\n");
    assert_eq!(cut["pieces"].as_array().map(Vec::len), Some(2), "{cut}");
    let message = cut["message"].as_str().unwrap_or_default();
    assert!(
        message.contains("the cut is through: 2 pieces"),
        "{message}"
    );
}

/// The rest of what a first-time user meets: R in the middle of a cut puts the body and the
/// scene's blade back; a blade drawn with D on the object (it would cut away from it) is
/// flagged at once and X flips it (twice more: away, and said so, then back); ten wheel
/// notches toward the object stop short of it; Esc drops a blade begun and says so;
/// Ctrl+Q quits, and the state is dumped on that exit too.
#[test]
fn reset_flags_a_blade_facing_away_flips_it_zooms_and_quits_with_ctrl_q() {
    if !can_run() {
        return;
    }
    let dir = temp_dir("reset-flip");
    let scene = include_str!("../../../scenes/default.toml");
    // R one second after C: at the viewer's 0.1 m/s and at most real time the blade is
    // then at most 0.1 m down, half of the 0.21 m it needs to be through (its edge
    // starts 0.1625 m up, 0.05 m wide). At two seconds a viewer running at full real
    // time was through before R.
    let mut script = String::from(
        "2.0 click 805 450\n2.5 key C\n3.5 key R\n5.0 key 1\n5.5 key B\n6.0 click 420 200\n\
         6.5 click 1200 200\n7.0 click 805 450\n7.5 key X\n7.7 key X\n7.9 key X\n\
         8.0 move 805 450\n",
    );
    for k in 0..10 {
        script.push_str(&format!("{:.1} scroll 1\n", 8.2 + 0.2 * k as f64));
    }
    script.push_str("10.4 key B\n10.7 key Escape\n11.0 key ctrl+Q\n");
    let state = run_viewer(&dir, scene, &script);
    let context = serde_json::to_string_pretty(&state).unwrap_or_default();
    let messages: Vec<&str> = state["messages"]
        .as_array()
        .expect("messages")
        .iter()
        .filter_map(|m| m.as_str())
        .collect();
    let said = |what: &str| messages.iter().any(|m| m.contains(what));

    // R: one piece, every spring back, the scene's blade where the scene put it.
    assert!(said("reset: the body as it started"), "{context}");
    assert_eq!(
        state["pieces"].as_array().map(Vec::len),
        Some(1),
        "{context}"
    );
    assert_eq!(
        state["blades"][0]["travel"].as_f64(),
        Some(0.0),
        "{context}"
    );
    // (13 x 7 x 9 particles: `sectio info scenes/default.toml`.)
    assert_eq!(
        state["springs"],
        serde_json::json!({"structural": 2186, "shear": 3888, "bend": 1915}),
        "{context}"
    );

    // A reset stops the cut; it is not reported as a cut that went through.
    assert!(!said("the cut is through"), "{context}");

    // The drawn blade was flagged when D was clicked, and X turned it to cut downward
    // (its body above the edge: D, on the object's front face, tilts it towards the
    // camera).
    assert!(said("faces away from the object: X flips it"), "{context}");
    assert!(said("flipped: the blade cuts the other way"), "{context}");
    // The second X turned it away again, and said so; the third back.
    assert!(
        said("flipped; it now faces away from the object: X flips it back"),
        "{context}"
    );
    // Esc dropped the new blade begun at the end, and said so (its prompt stayed).
    assert!(said("new blade cancelled"), "{context}");
    assert_eq!(
        state["blades"].as_array().map(Vec::len),
        Some(2),
        "{context}"
    );
    assert!(
        vec3(&state["blades"][1]["direction"]).dot(Vec3::Y) > 0.7,
        "{context}"
    );

    // The wheel zoomed in, and stopped outside the box (0.3 x 0.15 x 0.2 m on the floor).
    let before = camera(&state["picks"][0]["camera"]);
    let after = camera(&state["camera"]);
    assert!(after.distance < 0.8 * before.distance, "{context}");
    let eye = after.eye();
    let (lo, hi) = (Vec3::new(-0.15, 0.0, -0.1), Vec3::new(0.15, 0.15, 0.1));
    let outside = eye.cmplt(lo - 0.025).any() || eye.cmpgt(hi + 0.025).any();
    assert!(
        outside,
        "the camera at {eye} went inside the object: {context}"
    );
}
