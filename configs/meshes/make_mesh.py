"""Writes blob.obj beside this file: a closed, cumulus-like test mesh made here (no
downloads). An icosphere pushed out by a few smooth lobes (towers), squashed and cut flat
at the bottom; every vertex moves along its own ray, so the surface stays closed and
watertight. Run: ``python configs/meshes/make_mesh.py``."""
from pathlib import Path

import numpy as np
import trimesh

# lobes: (direction, height, angular width in radians)
LOBES = [((0.0, 1.0, 0.0), 0.45, 0.6), ((0.8, 0.6, 0.2), 0.35, 0.45),
         ((-0.7, 0.5, -0.4), 0.3, 0.5), ((0.1, 0.4, -0.9), 0.25, 0.4),
         ((-0.3, 0.7, 0.8), 0.3, 0.35)]
SQUASH = (1.4, 0.8, 1.0)  # x, y, z scale after the lobes
FLOOR = -0.35             # the bottom is cut flat at this height (before squashing)


def make_blob(subdivisions: int = 3) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    d = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    r = np.ones(len(d))
    for direction, height, width in LOBES:
        a = np.asarray(direction) / np.linalg.norm(direction)
        angle = np.arccos(np.clip(d @ a, -1.0, 1.0))
        r += height * np.exp(-(angle / width) ** 2)
    v = d * r[:, None]
    v[:, 1] = np.maximum(v[:, 1], FLOOR)
    return trimesh.Trimesh(v * SQUASH, mesh.faces, process=False)


if __name__ == "__main__":
    out = Path(__file__).with_name("blob.obj")
    blob = make_blob()
    assert blob.is_watertight and blob.is_volume, "blob mesh must be closed"
    blob.export(out)
    print(f"wrote {out}: {len(blob.vertices)} vertices, {len(blob.faces)} faces")
