"""Write the sampled seams of the shipped examples (``problems/seams/*.csv``).

Run from anywhere: ``python problems/make_seams.py``. The files are committed; this script says
how they were made.

* ``s_curve.csv``: an S-shaped seam on a flat plate at z = 0.1 m (normals +z), 40 samples, mm.
* ``saddle.csv``: half of the saddle where a branch pipe (radius 50 mm, vertical axis) meets a
  main pipe (radius 100 mm, axis along x), 40 samples, m, with the main pipe's surface normals
  (they turn by 30 deg).
* ``saddle_wide.csv``: the same for a 40 mm branch on a 150 mm main pipe (normals turn by 15.5 deg).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent / "seams"


def s_curve(n: int = 40) -> np.ndarray:
    u = np.linspace(0.0, 1.0, n)
    x = 0.45 + 0.05 * np.sin(2 * np.pi * u)
    y = -0.15 + 0.30 * u
    z = np.full(n, 0.10)
    return np.column_stack([x * 1e3, y * 1e3, z * 1e3, np.zeros(n), np.zeros(n), np.ones(n)])


def saddle(n: int = 40, center=(0.5, 0.0, 0.05), r: float = 0.05, R: float = 0.10) -> np.ndarray:
    phi = np.linspace(-np.pi / 2, np.pi / 2, n)
    x, y = r * np.cos(phi), r * np.sin(phi)
    z = np.sqrt(R ** 2 - y ** 2)
    normals = np.column_stack([np.zeros(n), y, z]) / R
    return np.column_stack([x + center[0], y + center[1], z + center[2], normals])


def write(path: Path, rows: np.ndarray, header: str) -> None:
    lines = [header] + [", ".join(f"{v:.9f}" for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    HERE.mkdir(exist_ok=True)
    write(HERE / "s_curve.csv", s_curve(), "x, y, z, nx, ny, nz")
    write(HERE / "saddle.csv", saddle(), "x, y, z, nx, ny, nz")
    write(HERE / "saddle_wide.csv", saddle(center=(0.5, 0.0, 0.0), r=0.04, R=0.15), "x, y, z, nx, ny, nz")
