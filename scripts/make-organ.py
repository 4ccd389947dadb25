#!/usr/bin/env python3
"""Write an organ-like closed mesh: a smooth union of ellipsoids (a liver-like body of two
lobes with a flattened underside), as an OBJ file.

    python3 scripts/make-organ.py scenes/meshes/organ.obj [--cells 56]

The shape is the zero set of a signed distance (a smooth minimum of the ellipsoids'
approximate distances, cut by a smooth plane underneath), triangulated by marching
tetrahedra on a regular grid: each cube split into Kuhn's six tetrahedra along one
diagonal, the same in every cube, so neighbouring cubes share whole faces and the mesh is
closed and manifold by construction. Vertices lie where the distance changes sign along
the edges (linear interpolation), welded by edge; triangles face outward (toward
positive distance). Only numpy is needed; the output is deterministic.
"""

import argparse
import itertools

import numpy as np

# (centre [m], radii [m]) of the lobes.
LOBES = [
    ((0.000, 0.045, 0.000), (0.085, 0.045, 0.060)),  # the right lobe, the larger
    ((0.075, 0.040, 0.020), (0.055, 0.032, 0.045)),  # the left lobe
    ((-0.040, 0.050, -0.025), (0.045, 0.035, 0.040)),  # a bulge at the back
]
SMOOTH = 0.02  # blend width of the smooth minimum [m]
FLOOR = 0.012  # the underside is flattened at this height [m]


def ellipsoid(p, centre, radii):
    """Approximate signed distance to an ellipsoid (Quilez's bound)."""
    q = (p - np.asarray(centre)) / np.asarray(radii)
    k0 = np.linalg.norm(q, axis=-1)
    k1 = np.linalg.norm(q / np.asarray(radii), axis=-1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def smooth_min(a, b, k):
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def distance(p):
    d = ellipsoid(p, *LOBES[0])
    for lobe in LOBES[1:]:
        d = smooth_min(d, ellipsoid(p, *lobe), SMOOTH)
    # Flatten the underside: the smooth maximum with the half-space above y = FLOOR.
    below = FLOOR - p[..., 1]
    return -smooth_min(-d, -below, SMOOTH / 2)


# Kuhn's six tetrahedra of a cube: corner 0 to corner 7 through one corner per axis.
def kuhn_tets():
    tets = []
    for perm in itertools.permutations(range(3)):
        v1 = 1 << perm[0]
        v2 = v1 | (1 << perm[1])
        tets.append((0, v1, v2, 7))
    return tets


def corner_offset(k):
    return np.array([k & 1, (k >> 1) & 1, (k >> 2) & 1])


def march(cells):
    lo = np.array([-0.11, 0.0, -0.09])
    hi = np.array([0.15, 0.10, 0.09])
    h = (hi - lo).max() / cells
    n = np.ceil((hi - lo) / h).astype(int) + 1
    axes = [lo[a] + h * np.arange(n[a]) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    d = distance(grid)
    d[d == 0.0] = 1e-12  # no vertex exactly on the surface
    vertices, index, triangles = [], {}, []

    def vertex(a, b):
        key = (min(a, b), max(a, b))
        if key not in index:
            da, db = d[a], d[b]
            s = da / (da - db)
            pa, pb = grid[a], grid[b]
            index[key] = len(vertices)
            vertices.append(pa + (pb - pa) * s)
        return index[key]

    inside = d < 0
    # Cubes whose corners are not all on one side.
    mixed = np.zeros(tuple(n - 1), dtype=bool)
    all_in = np.ones(tuple(n - 1), dtype=bool)
    for k in range(8):
        o = corner_offset(k)
        c = inside[o[0] : n[0] - 1 + o[0], o[1] : n[1] - 1 + o[1], o[2] : n[2] - 1 + o[2]]
        mixed |= c
        all_in &= c
    mixed &= ~all_in
    tets = kuhn_tets()
    for cube in zip(*np.nonzero(mixed)):
        cube = np.array(cube)
        corners = [tuple(cube + corner_offset(k)) for k in range(8)]
        for tet in tets:
            p = [corners[k] for k in tet]
            ins = [q for q in p if inside[q]]
            out = [q for q in p if not inside[q]]
            if not ins or not out:
                continue
            if len(ins) == 1 or len(out) == 1:
                lone, others = (ins[0], out) if len(ins) == 1 else (out[0], ins)
                tris = [[vertex(lone, q) for q in others]]
            else:
                (a, b), (c, e) = ins, out
                quad = [vertex(a, c), vertex(a, e), vertex(b, e), vertex(b, c)]
                tris = [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
            towards_out = np.mean([grid[q] for q in out], axis=0) - np.mean(
                [grid[q] for q in ins], axis=0
            )
            for t in tris:
                a, b, c = (vertices[v] for v in t)
                if np.dot(np.cross(b - a, c - a), towards_out) < 0:
                    t = [t[0], t[2], t[1]]
                triangles.append(t)
    return np.array(vertices), triangles


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--cells", type=int, default=56, help="grid cells along the longest side")
    args = ap.parse_args()
    v, t = march(args.cells)
    with open(args.out, "w") as f:
        f.write("# An organ-like body: scripts/make-organ.py (smooth union of ellipsoids, marching tetrahedra)\n")
        f.write(f"# {len(v)} vertices, {len(t)} triangles, metres\n")
        for p in v:
            f.write(f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n")
        for tri in t:
            f.write(f"f {tri[0] + 1} {tri[1] + 1} {tri[2] + 1}\n")
    print(f"{args.out}: {len(v)} vertices, {len(t)} triangles")


if __name__ == "__main__":
    main()
