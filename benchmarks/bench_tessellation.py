"""Benchmark: periodic Laguerre tessellation and VTK export of 10^5 2D cells (target < 20 s).

Run by hand from the repository root::

    PYTHONPATH=src:tests python benchmarks/bench_tessellation.py [n_particles [out_dir]]

(``out_dir`` keeps the files and PNGs; default a temporary directory.)

The packing is a jittered hexagonal arrangement of polydisperse disks (radii 0.35-0.5) with
bonded contacts (gap tolerance 0.2); the results are synthetic datasets of the right shapes
(tests/vtk_fixtures.py), not the calculators' output.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from granmod.tessellation import laguerre_cells
from granmod.vtk import snapshot_png, write_scene_vtk
from vtk_fixtures import perturbed_hexagonal, synthetic_results


def timed(label, fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    dt = time.perf_counter() - t0
    print(f"{label:<48s} {dt:8.2f} s")
    return out, dt


def main(n: int = 100_000, out: str | None = None) -> None:
    nx = round(np.sqrt(n * 2 / np.sqrt(3)))
    ny = round(n / nx)
    p, _ = timed("packing (jittered hexagonal, find_contacts)", perturbed_hexagonal, nx, ny)
    print(f"N = {p.n_particles}, M = {p.n_contacts}, z = {p.coordination:.2f}")
    res_all, _ = timed(
        "synthetic results (discrete, uniform, local, sc)",
        synthetic_results,
        p,
        ("discrete", "uniform", "local", "sc"),
    )
    tess, t_tess = timed("laguerre_cells", laguerre_cells, p)
    err = abs(tess.total_volume - p.volume) / p.volume
    print(f"  sum of areas vs cell area: relative error {err:.1e}; margin {tess.margin:.2f}")
    with tempfile.TemporaryDirectory() as scratch:
        tmp = out or scratch
        _, t1 = timed(
            "write_scene_vtk, 1 method (tessellation reused)",
            write_scene_vtk,
            p,
            {"discrete": res_all["discrete"]},
            tmp,
            "one",
            tessellation=tess,
        )
        _, t4 = timed(
            "write_scene_vtk, 4 methods (tessellation reused)",
            write_scene_vtk,
            p,
            res_all,
            tmp,
            "four",
            tessellation=tess,
        )
        _, _t_full = timed(
            "tessellate + write, 1 method (end to end)",
            write_scene_vtk,
            p,
            {"discrete": res_all["discrete"]},
            tmp,
            "e2e",
        )
        size = sum(f.stat().st_size for f in Path(tmp, "four").iterdir()) / 2**20
        print(f"  4-method scene on disk: {size:.0f} MiB")
        timed(
            "snapshot_png cells (tessellation reused)",
            snapshot_png,
            p,
            res_all["sc"],
            Path(tmp, "cells.png"),
            tessellation=tess,
        )
        timed(
            "snapshot_png contacts",
            snapshot_png,
            p,
            res_all["sc"],
            Path(tmp, "contacts.png"),
            kind="contacts",
        )
        timed(
            "snapshot_png contacts, 30 x 30 window",
            snapshot_png,
            p,
            res_all["sc"],
            Path(tmp, "contacts_window.png"),
            kind="contacts",
            region=(0.0, 30.0, 0.0, 30.0),
        )
    print(f"tessellate + write 1 method: {t_tess + t1:.2f} s; 4 methods: {t_tess + t4:.2f} s")
    # 3D for reference: 20^3 jittered cubic spheres
    p3, _ = timed("3D packing 20^3 (jittered cubic)", perturbed_hexagonal, 20, 0, dim=3)
    r3 = synthetic_results(p3, ("discrete",))
    t3, _ = timed(f"3D laguerre_cells, N = {p3.n_particles}", laguerre_cells, p3)
    err = abs(t3.total_volume - p3.volume) / p3.volume
    print(f"  sum of volumes vs cell volume: relative error {err:.1e}")
    with tempfile.TemporaryDirectory() as scratch:
        timed(
            "3D write_scene_vtk, 1 method", write_scene_vtk, p3, r3, scratch, "s3", tessellation=t3
        )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100_000, *sys.argv[2:3])
