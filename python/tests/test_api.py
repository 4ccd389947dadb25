"""The Python API against the command line, its errors, its arrays, and the GIL."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter

import numpy as np
import pytest

import sectio
from conftest import SMALL



def without_wall(summary):
    return {k: v for k, v in summary.items() if k != "wall_time_s"}


def test_run_gives_the_command_lines_summary(sectio_bin, scenes, tmp_path):
    scene = scenes / "paper-soft.toml"
    cli_out, py_out = tmp_path / "cli", tmp_path / "py"
    subprocess.run(
        [str(sectio_bin), "run", str(scene), "--steps", "5700", "--out", str(cli_out),
         "--backend", "cpu", "--threads", "2"],
        check=True, capture_output=True,
    )
    cli = json.loads((cli_out / "summary.json").read_text())
    py = sectio.run(scene, steps=5700, out=py_out, backend="cpu", threads=2)
    assert py == json.loads((py_out / "summary.json").read_text())
    # The cut (at t = 1 s) happened, and every number agrees, not only the piece count.
    assert cli["cuts"]["springs_cut"] > 0 and len(cli["pieces"]) >= 2
    assert without_wall(py) == without_wall(cli)


def test_stepping_by_hand_matches_run(scenes, tmp_path):
    scene = sectio.Scene.from_file(scenes / "default.toml")
    ran = sectio.run(scene, steps=300, out=tmp_path, backend="cpu", threads=1)
    sim = sectio.Simulation(scene, backend="cpu", threads=2)
    for _ in range(100):
        sim.step()
    sim.step(200)
    assert sim.steps == 300
    assert sim.time == pytest.approx(ran["sim_time_s"])
    mine = without_wall(sim.summary())
    theirs = without_wall(ran)
    # Bit-identical whatever the thread count; only the engine's description differs.
    assert mine.pop("engine") == "cpu, 2 thread(s)" and theirs.pop("engine") == "cpu, 1 thread(s)"
    assert mine == theirs


def test_arrays_have_the_right_shapes_and_types():
    sim = sectio.Simulation(sectio.Scene.from_toml(SMALL), backend="cpu")
    n = sim.particles_count
    assert n == 5 * 3 * 4
    for array in (sim.positions(), sim.velocities()):
        assert array.shape == (n, 3) and array.dtype == np.float32
        assert array.flags["C_CONTIGUOUS"] and array.flags["WRITEABLE"]
    ids = sim.piece_ids()
    assert ids.shape == (n,) and ids.dtype == np.uint32
    assert sim.present().all() and sim.present().dtype == np.bool_
    # One copy: NumPy owns the buffer the extension filled (the reshape is a view of it).
    x = sim.positions()
    assert not x.flags["OWNDATA"] and type(x.base.base).__name__ == "PySliceContainer"
    x0 = sim.positions()
    # The box is centred in x and z and stands on the floor (y = 0).
    assert np.allclose(x0.min(axis=0), [-0.05, 0.0, -0.0375])
    assert np.allclose(x0.max(axis=0), [0.05, 0.05, 0.0375])
    # A new array each call: editing one changes nothing else.
    x0[:] = 7.0
    assert sim.positions()[:, 0].max() == pytest.approx(0.05)
    sim.step(50)
    v = sim.velocities()
    assert np.abs(v).max() > 0 and np.isfinite(v).all()


def test_scene_errors_are_value_errors_with_file_line_column(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace('preset = "soft"', "youngs_modulos = 5e4"))
    with pytest.raises(sectio.SceneError) as e:
        sectio.Scene.from_file(bad)
    assert isinstance(e.value, ValueError)
    assert str(e.value).startswith(f"{bad}:8:1: material.youngs_modulos: unknown field")
    assert "youngs_modulus" in str(e.value)
    with pytest.raises(sectio.SceneError, match=r"<toml>:5:1: object.density: value -1 is out of range"):
        sectio.Scene.from_toml(SMALL.replace("density = 1000.0", "density = -1"))
    with pytest.raises(sectio.SceneError, match="No such file|cannot read"):
        sectio.Scene.from_file(tmp_path / "missing.toml")


def test_scenes_from_dicts_and_values_by_key():
    d = {"object": {"size": [0.1, 0.05, 0.075], "step": 0.025, "density": 1000.0},
         "material": {"youngs_modulus": 5e4}, "solver": {"dt": 1e-3}}
    scene = sectio.Scene.from_dict(d, name="mine")
    assert scene.name == "mine" and scene.particles == 60 and scene.dt == pytest.approx(1e-3)
    assert sectio.Scene.from_dict({**d, "object": {**d["object"], "step": np.float64(0.025)}}).particles == 60
    finer = scene.with_values({"object.step": 0.0125})
    assert finer.particles == 9 * 5 * 7 and scene.particles == 60
    with pytest.raises(sectio.SceneError, match=r"object.stpe: unknown field `stpe`: expected one of"):
        scene.with_values({"object.stpe": 0.01})
    with pytest.raises(sectio.SceneError, match=r"blades.3.d: blades has 1 entry \(index 0 to 0\)"):
        sectio.Scene.from_toml(SMALL).with_values({"blades.3.d": [0, 1, 0]})
    with pytest.raises(sectio.SceneError, match="material.youngs_modulus: value -1 is out of range"):
        scene.with_values({"material.youngs_modulus": -1})
    with pytest.raises(sectio.SceneError, match="cannot go into a scene"):
        sectio.Scene.from_dict({"object": {"size": object()}})
    with pytest.raises(sectio.SceneError, match="blades.0.d: the scene has no list blades"):
        scene.with_values({"blades.0.d": [0, 1, 0]})
    # No line:column for text the package wrote: the key and the field instead.
    with pytest.raises(sectio.SceneError, match=r"^<dict>: object.density: value -1 is out of range"):
        sectio.Scene.from_dict({**d, "object": {**d["object"], "density": -1}})
    # None removes a key: a preset scene swept by modulus.
    preset = sectio.Scene.from_dict({**d, "material": {"preset": "soft"}})
    with pytest.raises(sectio.SceneError, match="either material.preset or material.youngs_modulus"):
        preset.with_values({"material.youngs_modulus": 2e4})
    assert preset.with_values({"material.preset": None, "material.youngs_modulus": 2e4}).particles == 60


def test_blades_follow_the_scenes_rules():
    with pytest.raises(sectio.BladeError, match="blade width: value 0 is out of range"):
        sectio.Blade([0, 0, 0], [1, 0, 0], [0, 1, 0], width=0.0)
    with pytest.raises(sectio.BladeError, match="coincide"):
        sectio.Blade([0, 0, 0], [0, 0, 0], [0, 1, 0])
    with pytest.raises(sectio.BladeError, match="Δs"):
        sectio.Blade([0, 0, 0], [1, 0, 0], [0, 1, 0], width=0.01, ds=0.02)
    with pytest.raises(sectio.BladeError, match="blade friction: value -1 is out of range"):
        sectio.Blade([0, 0, 0], [1, 0, 0], [0, 1, 0], friction=-1)
    soft = sectio.Blade([0, 0, 0], [1, 0, 0], [0, 1, 0], obstacle=False, compliance=1e-3)
    assert (soft.obstacle, soft.friction, soft.compliance) == (False, pytest.approx(0.1), pytest.approx(1e-3))
    sim = sectio.Simulation(sectio.Scene.from_toml(SMALL), backend="cpu")
    with pytest.raises(sectio.BladeError, match='no blade named "up": there are \\["down"\\]'):
        sim.cut("up")
    with pytest.raises(sectio.BladeError, match="no blade number 4"):
        sim.cut(4)
    with pytest.raises(sectio.BladeError, match="every: value 0 is out of range"):
        sim.cut(0, 0.1, every=0)
    with pytest.raises(sectio.BladeError, match="every .* or speed .*, not both"):
        sim.cut(0, 0.1, every=2, speed=1.0)
    with pytest.raises(sectio.BladeError, match="speed: value -1 is out of range"):
        sim.retract(0, 0.1, speed=-1.0)
    with pytest.raises(ValueError, match="backend quantum: not a backend"):
        sectio.Simulation(sectio.Scene.from_toml(SMALL), backend="quantum")
    with pytest.raises(ValueError, match="threads 0"):
        sectio.Simulation(sectio.Scene.from_toml(SMALL), threads=0)
    with pytest.raises(ValueError, match="steps or duration"):
        sectio.run(sectio.Scene.from_toml(SMALL), steps=10, duration=1.0)


def test_a_stroke_at_a_speed_goes_that_fast_in_simulated_time():
    sim = sectio.Simulation(sectio.Scene.from_toml(SMALL), backend="cpu")
    start = sim.blades()[0].travel
    ds, dt = sim.blades()[0].ds, sim.dt
    steps = 40
    sim.cut("down", 1.0, speed=0.5)
    sim.step(steps)
    travel = sim.blades()[0].travel - start
    # 0.5 m/s for `steps` steps, the first Δs at once, to within one move.
    assert abs(travel - (0.5 * steps * dt + ds)) <= ds + 1e-6


def test_a_blade_cuts_the_body_in_two():
    sim = sectio.Simulation(sectio.Scene.from_toml(SMALL), backend="cpu")
    before = sim.alive_springs()
    sim.cut("down", every=1)  # until through
    assert sim.cutting
    while sim.cutting:
        sim.step(10)
    after = sim.alive_springs()
    assert sum(after.values()) < sum(before.values())
    pieces = sim.pieces()
    assert len(pieces) == 2 and sum(p["particles"] for p in pieces) == 60
    assert len(set(sim.piece_ids().tolist())) == 2
    # A blade of our own, added by name, then moved at once.
    extra = sectio.Blade([0.0125, 0.1, -0.1], [0.0125, 0.1, 0.1], [0.0125, 0.3, 0.0], name="across")
    assert sim.add_blade(extra) == 1 and [b.name for b in sim.blades()] == ["down", "across"]
    assert sim.blades()[1].obstacle and sim.blades()[1].friction == pytest.approx(0.1)
    with pytest.raises(sectio.BladeError, match='already has a blade named "across"'):
        sim.cut(extra)
    assert sim.move_blade("across", 0.2)["broken"] > 0
    assert len(sim.pieces()) == 4
    assert sim.blades()[1].travel == pytest.approx(0.2)


def test_cutting_means_a_stroke_in_progress_not_an_action_to_come():
    later = SMALL + "\n[[actions]]\nat = 0.05\nblade = \"down\"\ncut = 0.02\nevery = 10\n"
    sim = sectio.Simulation(sectio.Scene.from_toml(later), backend="cpu")
    assert not sim.cutting
    sim.step(60)
    assert sim.cutting
    sim.step(200)
    assert not sim.cutting and sim.blades()[0].travel == pytest.approx(0.02)


def test_pins_forces_and_pulls():
    weightless = SMALL.replace("[solver]", "[world]\ngravity = [0.0, 0.0, 0.0]\ndrag = 0.0\nfriction = 0.0\n[solver]")
    sim = sectio.Simulation(sectio.Scene.from_toml(weightless), backend="cpu")
    x0 = sim.positions()
    sim.pin([0, 1])
    assert sim.pinned() == [0, 1]
    sim.pull([59], target=x0[59] + [0.05, 0.0, 0.0])
    sim.step(300)
    x = sim.positions()
    assert np.array_equal(x[[0, 1]], x0[[0, 1]])
    assert x[59, 0] > x0[59, 0] + 0.002, "pulled along +x"
    sim.clear_forces()
    sim.pin([0, 1], pinned=False)
    assert sim.pinned() == []
    # A constant force on a free body: its momentum grows by F t.
    free = sectio.Simulation(sectio.Scene.from_toml(weightless), backend="cpu")
    free.apply_force([30], [0.0, 0.0, 1.0])
    free.step(100)
    m = free.masses().astype(np.float64)
    assert m.shape == (60,) and m.sum() == pytest.approx(1000.0 * 0.1 * 0.05 * 0.075, rel=1e-5)
    momentum = (free.velocities() * m[:, None]).sum(axis=0)
    assert momentum[2] == pytest.approx(1.0 * free.time, rel=1e-3)
    with pytest.raises(ValueError, match="particle 60: out of range: allowed 0 to 59"):
        sim.pin([60])
    with pytest.raises(ValueError, match=r"strength -1: allowed a finite number > 0 \[N/m per kg\]"):
        sim.pull([0], [0.0, 0.0, 0.0], strength=-1.0)


def test_a_blow_up_raises_and_the_summaries_say_so(tmp_path, monkeypatch):
    unstable = SMALL.replace("dt = 1e-3", "dt = 0.05")
    sim = sectio.Simulation(sectio.Scene.from_toml(unstable), backend="cpu")
    with pytest.raises(sectio.SimulationError, match="blew up"):
        sim.step(2000)
    assert "blew up" in sim.summary()["error"]
    with pytest.raises(sectio.SimulationError, match="stopped earlier: the simulation blew up"):
        sim.step()
    # out=None: out/<scene name> under the current directory, as `sectio run`.
    monkeypatch.chdir(tmp_path)
    summary = sectio.run(sectio.Scene.from_toml(unstable, name="unstable"), steps=2000, backend="cpu")
    assert "blew up" in summary["error"]
    assert json.loads((tmp_path / "out" / "unstable" / "summary.json").read_text()) == summary


def test_ctrl_c_stops_a_run_and_its_summary_says_interrupted(tmp_path):
    scene = sectio.Scene.from_file(sectio_scene("paper-soft.toml"))
    # Python's own Ctrl+C handler, as in a terminal: a process started in the background
    # by a shell without job control inherits SIGINT ignored, and Python then keeps
    # ignoring it (the run went on for its whole minute and the test failed).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    started = time.perf_counter()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            sectio.run(scene, duration=60.0, out=tmp_path, backend="cpu")
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert time.perf_counter() - started < 5.0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["error"] == "interrupted" and 0 < summary["steps"] < 300_000


def test_a_thread_reading_while_another_steps_waits_instead_of_deadlocking():
    sim = sectio.Simulation(sectio.Scene.from_file(sectio_scene("paper-soft.toml")), backend="cpu")
    reads = []
    stepping = threading.Thread(target=sim.step, args=(2000,))
    stepping.start()
    while stepping.is_alive():
        reads.append(sim.positions().shape)
        sim.steps  # noqa: B018 - a read through the same lock
    stepping.join()
    assert reads and all(r == (1683, 3) for r in reads)
    assert sim.steps == 2000


def test_the_gil_is_released_while_stepping():
    scene = sectio.Scene.from_file(sectio_scene("paper-soft.toml"))
    sim = sectio.Simulation(scene, backend="cpu", threads=1)
    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    counter = threading.Thread(target=count)
    counter.start()
    time.sleep(0.02)
    # One call long enough to see (one call: a loop would let the counter in between calls).
    n = 500
    while True:
        started = time.perf_counter()
        sim.step(n)
        ended = time.perf_counter()
        if ended - started > 0.2:
            break
        n *= 4
    stop.set()
    counter.join()
    during = [t for t in ticks if started < t < ended]
    # A thread that cannot run while step() holds the GIL would tick at most once or twice.
    assert len(during) > 20, f"{len(during)} ticks in {ended - started:.2f} s of stepping"


def sectio_scene(name):
    from conftest import SCENES

    return SCENES / name


def closed_pieces(surface):
    """Per piece: its number of directed edges without exactly one triangle the other
    way round (0 when it is closed and consistently oriented), and the volume it
    encloses (divergence theorem)."""
    out = {}
    points, tris = surface["points"].astype(np.float64), surface["triangles"]
    for piece in np.unique(surface["piece"]):
        t = tris[surface["piece"] == piece]
        edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
        count = Counter(map(tuple, edges.tolist()))
        open_edges = sum(n != 1 or count.get((b, a)) != 1 for (a, b), n in count.items())
        a, b, c = points[t[:, 0]], points[t[:, 1]], points[t[:, 2]]
        out[int(piece)] = (open_edges, float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0))
    return out


def test_the_surface_from_python_is_closed_per_piece_and_exports(scenes, tmp_path):
    """The pieces' surface as arrays: each piece closed, its volume the mesh's; after a
    cut, two pieces with cut faces; export() writes what `sectio export` writes."""
    scene = sectio.Scene.from_file(scenes / "sphere-cut.toml").with_values({"object.step": 0.012})
    sim = sectio.Simulation(scene, backend="cpu", threads=1)
    s = sim.surface()
    assert s["points"].dtype == np.float32 and s["points"].shape[1] == 3
    assert s["normals"].shape == s["points"].shape
    assert np.allclose(np.linalg.norm(s["normals"], axis=1), 1.0, atol=1e-5)
    assert s["triangles"].dtype == np.uint32 and s["triangles"].max() < len(s["points"])
    assert len(s["piece"]) == len(s["cut_face"]) == len(s["triangles"]) and not s["cut_face"].any()
    pieces = closed_pieces(s)
    assert list(pieces) == [0] and pieces[0][0] == 0
    # The volume the surface encloses is the mass's (ρ = 1000): 1.8 % less at r / p = 5
    # (the mass is the mesh's volume, the surface cuts its curve in chords a cell long).
    assert pieces[0][1] == pytest.approx(sim.masses().sum() / 1000.0, rel=0.03)
    assert sim.move_blade("knife", 0.5)["broken"] > 0
    cut = sim.surface()
    halves = closed_pieces(cut)
    assert len(halves) == 2 and all(open_edges == 0 for open_edges, _ in halves.values())
    assert set(np.unique(cut["piece"]).tolist()) == set(np.unique(sim.piece_ids()[sim.present()]).tolist())
    assert cut["cut_face"].any() and not cut["cut_face"].all()
    assert sum(v for _, v in halves.values()) == pytest.approx(pieces[0][1], rel=0.01)
    for name, magic in [("s.vtp", b"<?xml"), ("s.obj", b"# sectio"), ("s.ply", b"ply\n"), ("s.glb", b"glTF")]:
        sim.export(tmp_path / name)
        assert (tmp_path / name).read_bytes().startswith(magic), name
    sim.export(tmp_path / "s.mesh", format="ply")
    assert (tmp_path / "s.mesh").read_bytes().startswith(b"ply\n")
    with pytest.raises(ValueError, match=r"format stl: not a surface format"):
        sim.export(tmp_path / "s.stl", format="stl")
    with pytest.raises(ValueError, match=r"path .*s\.stl: give format"):
        sim.export(tmp_path / "s.stl")
    with pytest.raises(OSError, match=r"no-such-folder"):
        sim.export(tmp_path / "no-such-folder" / "s.obj")


def test_run_writes_a_surface_series(tmp_path):
    summary = sectio.run(sectio.Scene.from_toml(SMALL), steps=20, surface_every=10, out=tmp_path)
    assert summary["steps"] == 20
    assert sorted(p.name for p in (tmp_path / "surfaces").iterdir()) == ["000000.vtp", "000010.vtp", "000020.vtp"]
    assert "surfaces/000020.vtp" in (tmp_path / "surfaces.pvd").read_text()
    with pytest.raises(ValueError, match="surface_every 0"):
        sectio.run(sectio.Scene.from_toml(SMALL), steps=20, surface_every=0, out=tmp_path)


def test_a_mesh_object_from_python(scenes, tmp_path):
    """Issue 18: a scene with a mesh object loads from its file (the mesh found beside
    it), with values changed, and weighs ρ times the mesh's volume."""
    scene = sectio.Scene.from_file(scenes / "sphere-cut.toml")
    coarse = scene.with_values({"object.step": 0.012})
    assert 0 < coarse.particles < scene.particles
    sim = sectio.Simulation(coarse, backend="cpu", threads=1)
    # The sphere of radius 0.06 m (840 flat triangles enclose a little less), ρ = 1000.
    ball = 1000.0 * 4.0 / 3.0 * np.pi * 0.06**3
    assert sim.masses().sum() == pytest.approx(ball, rel=0.02)
    sim.step(10)
    assert len(sim.pieces()) == 1
    with pytest.raises(sectio.SceneError, match=r"object.mesh: .*missing.ply: cannot be read"):
        scene.with_values({"object.mesh": "missing.ply"})
    with pytest.raises(sectio.SceneError, match=r"object.mesh: .*is not a valid PLY file"):
        bad = tmp_path / "bad.ply"
        bad.write_text("ply\nformat ascii 1.0\nelement vertex 1\nend_header\nnonsense\n")
        scene.with_values({"object.mesh": str(bad)})


def test_a_headless_gpu_probe_prints_nothing(tmp_path):
    """Without XDG_RUNTIME_DIR (a container, CI), looking for GPU adapters printed
    libwayland's "error: XDG_RUNTIME_DIR is invalid ..." twice per run, though nothing
    failed; the package quiets it as the command line does."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("XDG_RUNTIME_DIR", "NODEVICE_SELECT", "MESA_VK_DEVICE_SELECT", "WAYLAND_DISPLAY")}
    code = f"import sectio; sectio.run(sectio.Scene.from_toml({SMALL!r}), steps=2, backend='auto', out={str(tmp_path)!r})"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stderr == "", done.stderr
