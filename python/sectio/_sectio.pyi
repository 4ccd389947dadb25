"""Type stubs of sectio's native extension (python/src/lib.rs)."""

import os
from typing import Any, Sequence

import numpy as np
import numpy.typing as npt

__version__: str

Vec3 = Sequence[float]
Path = str | os.PathLike[str]

class SceneError(ValueError):
    """A scene that cannot be used: file:line:column, the field, the value, what is allowed."""

class BladeError(ValueError):
    """A blade or blade move that breaks the rules a scene's blades follow."""

class SimulationError(RuntimeError):
    """The simulation could not go on (it blew up, or the GPU failed)."""

class Scene:
    """A scene: lattice, material, world, solver, blades and actions."""

    @staticmethod
    def from_file(path: Path) -> Scene:
        """Read a scene file (TOML). Raises SceneError with file:line:column."""
    @staticmethod
    def from_toml(text: str, name: str = "scene") -> Scene:
        """A scene from TOML text."""
    @staticmethod
    def from_dict(d: dict[str, Any], name: str = "scene") -> Scene:
        """A scene from a dictionary shaped like the TOML file."""
    def with_values(self, values: dict[str, Any], name: str | None = None) -> Scene:
        """A copy with fields set by dotted key: {"material.youngs_modulus": 5e4,
        "blades.0.d": [0, 1, 0]}; None removes a key. Raises SceneError naming the key."""
    def to_toml(self) -> str:
        """The scene's TOML text."""
    @property
    def name(self) -> str: ...
    @property
    def source(self) -> os.PathLike[str]:
        """Its file, or "<toml>" / "<dict>"."""
    @property
    def particles(self) -> int: ...
    @property
    def dt(self) -> float:
        """The integration step [s]."""
    @property
    def spacing(self) -> float:
        """The lattice spacing p [m]."""
    @property
    def blades(self) -> list[str]:
        """The blades' names; a blade's index is its place here."""

class Blade:
    """The edge A-B, its body `width` deep towards the direction point D (behind the edge:
    it cuts moving away from D), moving in steps of `ds`."""

    def __init__(
        self,
        a: Vec3,
        b: Vec3,
        d: Vec3,
        width: float = 0.05,
        ds: float = 0.005,
        name: str = "blade",
        obstacle: bool = True,
        friction: float | None = None,
        compliance: float | None = None,
    ) -> None:
        """obstacle: it holds the material back while inside it; friction (default 0.1) and
        compliance [m/N] (default 0) of that contact, as a scene's blades[i] keys."""
    @staticmethod
    def preset(preset: str, scene: Scene | Path, width: float = 0.05, ds: float = 0.005) -> Blade:
        """"above-diagonal": over the top face, edge along its diagonal, cutting down."""
    @property
    def name(self) -> str: ...
    @property
    def a(self) -> list[float]: ...
    @property
    def b(self) -> list[float]: ...
    @property
    def direction(self) -> list[float]:
        """Unit d from the edge into the blade's body; it cuts along -d."""
    @property
    def normal(self) -> list[float]: ...
    @property
    def width(self) -> float: ...
    @property
    def ds(self) -> float: ...
    @property
    def travel(self) -> float:
        """How far it has moved along its direction since placed [m]."""
    @property
    def obstacle(self) -> bool: ...
    @property
    def friction(self) -> float: ...
    @property
    def compliance(self) -> float:
        """[m/N]"""

BladeRef = int | str | Blade

class Simulation:
    """A running simulation of a scene."""

    def __init__(self, scene: Scene | Path, backend: str | None = None, threads: int | None = None) -> None:
        """backend: "cpu", "gpu", "auto" or None (the scene's solver.backend, auto unless it
        says); threads: CPU workers (None: the scene's solver.threads, else one per core)."""
    def step(self, n: int = 1) -> None:
        """Take n steps with the GIL released (Ctrl+C stops it). Raises SimulationError if
        it blows up; later calls raise too."""
    @property
    def time(self) -> float:
        """Simulated time [s]."""
    @property
    def steps(self) -> int: ...
    @property
    def dt(self) -> float: ...
    @property
    def particles_count(self) -> int:
        """Rows of the per-particle arrays: every place of the lattice (see present())."""
    @property
    def engine(self) -> str: ...
    @property
    def cutting(self) -> bool:
        """True while a stroke (cut(), retract() or a scene's action) is in progress."""
    def positions(self) -> npt.NDArray[np.float32]:
        """(N, 3) float32 positions [m], a new array."""
    def velocities(self) -> npt.NDArray[np.float32]:
        """(N, 3) float32 velocities [m/s], a new array."""
    def masses(self) -> npt.NDArray[np.float32]:
        """(N,) mass of every particle [kg]."""
    def present(self) -> npt.NDArray[np.bool_]:
        """(N,) which rows are particles (several objects leave places of the lattice empty)."""
    def piece_ids(self) -> npt.NDArray[np.uint32]:
        """(N,) piece id of every particle."""
    def surface(self) -> dict[str, npt.NDArray[Any]]:
        """The pieces' surface now: "points" (P, 3) float32, each point once; "normals"
        (P, 3) float32; "triangles" (T, 3) uint32, counter-clockwise from outside; per
        triangle "piece" (T,) uint32 and "cut_face" (T,) bool. Each piece is closed."""
    def export(self, path: Path, format: str | None = None) -> None:
        """Write the surface now as `sectio export` does: "vtp", "obj", "ply" or "gltf"
        (None: from the extension). ValueError for a format it does not write, OSError
        when the file cannot be written."""
    def alive_springs(self) -> dict[str, int]:
        """Alive springs by kind: structural, shear, bend."""
    def pieces(self) -> list[dict[str, Any]]:
        """Pieces with their metrics, largest first."""
    def summary(self) -> dict[str, Any]:
        """The same dictionary as `sectio run`'s summary.json."""
    def apply_force(self, indices: Sequence[int], force: Vec3) -> None:
        """A constant force [N] on each particle, every step until clear_forces()."""
    def pull(self, indices: Sequence[int], target: Vec3, strength: float = 2000.0) -> None:
        """Pull particles towards target [m] as the viewer's drag: a spring of `strength`
        [N/m per kg] times each particle's mass, critically damped, until clear_forces()."""
    def clear_forces(self) -> None: ...
    def pin(self, indices: Sequence[int], pinned: bool = True) -> None:
        """Pin particles where they are (pinned=False frees them)."""
    def pinned(self) -> list[int]: ...
    def blades(self) -> list[Blade]:
        """The blades as they are now, in index order."""
    def add_blade(self, blade: Blade) -> int:
        """Add a blade under its name (BladeError if one has that name); its index."""
    def cut(
        self,
        blade: BladeRef,
        distance: float | None = None,
        every: int | None = None,
        speed: float | None = None,
    ) -> None:
        """Start cutting: `distance` [m] along -d (None: until through), one ds every
        `every` steps or at `speed` [m/s] of simulated time (one of them; neither: every
        step), during the following step() calls (a scene's `cut = ...` action)."""
    def retract(
        self,
        blade: BladeRef,
        distance: float,
        every: int | None = None,
        speed: float | None = None,
    ) -> None: ...
    def stop(self, blade: BladeRef) -> None: ...
    def aim(self, blade: BladeRef, d: Vec3) -> None:
        """A new direction point D (the edge stays)."""
    def reposition(self, blade: BladeRef, a: Vec3, b: Vec3, d: Vec3) -> None: ...
    def move_blade(self, blade: BladeRef, distance: float) -> dict[str, int]:
        """Move the blade now, without stepping; {"broken": springs broken}."""

def run(
    scene: Scene | Path,
    steps: int | None = None,
    duration: float | None = None,
    out: Path | None = None,
    threads: int | None = None,
    backend: str | None = None,
    frames_every: int | None = None,
    surface_every: int | None = None,
) -> dict[str, Any]:
    """`sectio run`: simulate and return summary.json's dictionary (OUT: out/<name>).
    Ctrl+C stops it (KeyboardInterrupt; the summary says "interrupted")."""
