"""Speed against accuracy, measured: every method over growing N and Ks/Kn against discrete.

For every packing size ``N`` and ratio ``Ks/Kn`` the study runs each method on the same
packing and records its wall time, its peak memory and its error against the discrete
(exact) solution:

``stiffness_error``
    ``|C_v - C_v^d|_F / |C_v^d|_F`` of the Voigt stiffness.
``bulk_modulus_error``, ``shear_modulus_error``, ``c2222_error``
    Signed relative errors ``X / X^d - 1`` of the isotropic moduli and of ``C_2222``.
``cell_stress_error``
    ``RMS_n |sig^n - sig^n_d|_F / RMS_n |sig^n_d|_F`` of the cell stresses (eqn 27 for
    discrete, eqn 26 for the estimates, paper cell volumes in both) under the paper's load
    case ``eps_yy = 1e-4``.

Packings: :func:`granmod.synthetic.lattice_network` (perturbed triangular / fcc lattices,
bonds removed at random down to ``z``; 2D z = 4.5, 3D z = 6.5 by default), the same family
at every ``N`` so that the scaling is not confounded with the structure.

Time is the wall time of ``compute`` (stiffness and fields). Peak memory is the peak of the
memory traced by :mod:`tracemalloc` during the run (numpy arrays and Python objects); for
``discrete`` the Cholesky factor held inside PARDISO is not traced and ``factor_nnz * 12``
bytes (values and indices) are added. Both are measured in the same run.

Outputs: :func:`run_study` returns an :class:`xarray.Dataset` (dims ``dim``, ``n_target``,
``ks_kn``, ``method_label``: not ``method``, which ``Dataset.sel`` takes as its own keyword);
:func:`pareto_figure`, :func:`scaling_figure`, :func:`fit_exponents`
and :func:`markdown_table` read it; :func:`main` is what the workflow script calls.
"""

from __future__ import annotations

import json
import math
import platform
import time
import tracemalloc
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .calculators import get_calculator
from .errors import GranmodError, ParameterError
from .laws import LinearContactLaw
from .packing import Packing
from .styles import method_color, method_label, method_marker
from .synthetic import lattice_network

#: label -> (registry method, parameters)
METHOD_SPECS: dict[str, tuple[str, dict[str, Any]]] = {
    "discrete": ("discrete", {}),
    "uniform": ("uniform", {}),
    "local": ("local", {}),
    "sc": ("sc", {}),
    "cluster0": ("cluster", {"k": 0}),
    "cluster1": ("cluster", {"k": 1}),
    "cluster2": ("cluster", {"k": 2}),
    "cluster3": ("cluster", {"k": 3}),
    "sc_cluster1": ("cluster", {"k": 1, "average": "self_consistent"}),
    "krylov0.1": ("krylov", {"rtol": 0.1}),
    "krylov0.03": ("krylov", {"rtol": 0.03}),
    "krylov0.01": ("krylov", {"rtol": 0.01}),
    "krylov0.001": ("krylov", {"rtol": 0.001}),
}
DEFAULT_METHODS: tuple[str, ...] = (
    "discrete",
    "uniform",
    "local",
    "sc",
    "cluster1",
    "cluster2",
    "cluster3",
    "krylov0.1",
    "krylov0.03",
    "krylov0.01",
    "krylov0.001",
)
ERRORS: tuple[str, ...] = (
    "stiffness_error",
    "bulk_modulus_error",
    "shear_modulus_error",
    "c2222_error",
    "cell_stress_error",
)
_SIGNED = ("bulk_modulus_error", "shear_modulus_error", "c2222_error")
_LONG = {
    "n_particles": ("number of particles", "1"),
    "n_contacts": ("number of contacts", "1"),
    "coordination": ("coordination number 2M/N", "1"),
    "time": ("wall time of compute (stiffness and fields)", "s"),
    "peak_memory": ("peak traced memory during compute", "MiB"),
    "stiffness_error": ("relative Frobenius error of the Voigt stiffness", "1"),
    "bulk_modulus_error": ("relative error of the bulk modulus, K/K_d - 1", "1"),
    "shear_modulus_error": ("relative error of the shear modulus, G/G_d - 1", "1"),
    "c2222_error": ("relative error of C_2222, C/C_d - 1", "1"),
    "cell_stress_error": ("RMS cell stress error relative to the RMS discrete cell stress", "1"),
    "bulk_modulus": ("bulk modulus of the isotropic part", "stiffness"),
    "shear_modulus": ("shear modulus of the isotropic part", "stiffness"),
    "c2222": ("modulus C_2222", "stiffness"),
    "n_warnings": ("warnings emitted by the run", "1"),
    "failed": ("the method raised an error (message in attrs['failures'])", "1"),
}


def make_packing(n: int, dim: int, z: float | None = None, seed: int = 0) -> Packing:
    """The study's packing of about ``n`` particles (:func:`granmod.synthetic.lattice_network`)."""
    return lattice_network(int(n), dim, z=z, seed=seed)


def _moduli(ds: xr.Dataset) -> dict[str, float]:
    return {k: float(ds[k]) for k in ("bulk_modulus", "shear_modulus", "c2222")}


def measure(
    packing: Packing, law: LinearContactLaw, label: str, *, memory: bool = True
) -> tuple[xr.Dataset, float, float, int]:
    """Run method ``label`` of :data:`METHOD_SPECS` on ``packing``.

    The time is that of a run without tracing; with ``memory`` a second, traced run gives
    the peak memory (:mod:`tracemalloc` slows small runs 2-4x, so it is never timed).

    Returns the result dataset, the wall time (s), the peak memory (MiB, NaN without
    ``memory``) and the number of warnings it emitted (recorded, not raised).
    """
    if label not in METHOD_SPECS:
        raise ParameterError(f"method label must be one of {sorted(METHOD_SPECS)}, got {label!r}")
    method, params = METHOD_SPECS[label]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        ds = get_calculator(method, law, **params).compute(packing).result
        elapsed = time.perf_counter() - t0
        n_warn = len(caught)
        peak = math.nan
        if memory:
            tracing = tracemalloc.is_tracing()
            if not tracing:
                tracemalloc.start()
            tracemalloc.reset_peak()
            base = tracemalloc.get_traced_memory()[0]
            try:
                get_calculator(method, law, **params).compute(packing)
            finally:
                peak = float(tracemalloc.get_traced_memory()[1] - base)
                if not tracing:
                    tracemalloc.stop()
            if "factor_nnz" in ds:
                peak += 12 * int(ds["factor_nnz"])
            peak /= 2**20
    return ds, elapsed, peak, n_warn


def errors_against(ds: xr.Dataset, ref: xr.Dataset) -> dict[str, float]:
    """The error measures of the module docstring of result ``ds`` against discrete ``ref``."""
    Cv, Cd = ds["stiffness_voigt"].values, ref["stiffness_voigt"].values
    out = {"stiffness_error": float(np.linalg.norm(Cv - Cd) / np.linalg.norm(Cd))}
    for key in ("bulk_modulus", "shear_modulus", "c2222"):
        ref_v = float(ref[key])
        out[f"{key}_error"] = float(ds[key]) / ref_v - 1.0 if ref_v != 0 else math.nan
    if "cell_stress" in ds and "cell_stress" in ref:
        s = ds["cell_stress"].sel(load="paper").values
        sd = ref["cell_stress"].sel(load="paper").values
        rms_d = np.sqrt(np.mean(np.sum(sd**2, axis=(1, 2))))
        rms = np.sqrt(np.mean(np.sum((s - sd) ** 2, axis=(1, 2))))
        out["cell_stress_error"] = float(rms / rms_d) if rms_d > 0 else math.nan
    else:
        out["cell_stress_error"] = math.nan
    return out


# C901, PLR0913, PLR0915: the grid loop with its timing and failures; keyword options
def run_study(  # noqa: C901, PLR0913, PLR0915
    sizes: Mapping[int, Sequence[int]],
    ks_kn: Sequence[float] = (1e-3, 1e-2, 1e-1, 1.0),
    methods: Sequence[str] = DEFAULT_METHODS,
    *,
    kn: float = 1.0,
    z: Mapping[int, float] | None = None,
    seed: int = 0,
    max_n: Mapping[str, int] | None = None,
    memory: bool = True,
    warmup: bool = True,
    progress: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """Run every method on every (dim, N, Ks/Kn) and measure it (module docstring).

    Parameters
    ----------
    sizes : mapping
        ``{dim: [N, ...]}``, e.g. ``{2: [100, 1000], 3: [100]}``.
    ks_kn : sequence of float
        Ratios ``Ks/Kn``.
    methods : sequence of str
        Labels of :data:`METHOD_SPECS`; ``"discrete"`` is always run (the reference).
    kn : float
        Normal stiffness (the errors do not depend on it).
    z : mapping, optional
        Target coordination per dimension (default 4.5 in 2D, 6.5 in 3D).
    seed : int
        Seed of the packings.
    max_n : mapping, optional
        Largest N per method label (skipped above, NaN in the dataset), e.g.
        ``{"cluster3": 10**5, "cluster3@3": 10**4}`` (``label@dim``: for one dimension).
    memory : bool
        Measure the peak memory (a second, traced run of every method).
    warmup : bool
        Run every method once on a tiny packing first (imports, first-call costs; untimed).
    progress : callable, optional
        Called with a one-line message after every run.

    Returns
    -------
    xarray.Dataset
        Dims ``dim``, ``n_target``, ``ks_kn``, ``method_label``; NaN where not run. Failures (a
        method raising a :class:`~granmod.errors.GranmodError`) are marked ``failed`` and
        their messages listed in ``attrs["failures"]`` (JSON).
    """
    methods = list(dict.fromkeys(["discrete", *methods]))
    for m in methods:
        if m not in METHOD_SPECS:
            raise ParameterError(f"unknown method label {m!r}; known: {sorted(METHOD_SPECS)}")
    dims = sorted(int(d) for d in sizes)
    ns = sorted({int(n) for d in dims for n in sizes[d]})
    ratios = [float(r) for r in ks_kn]
    shape = (len(dims), len(ns), len(ratios), len(methods))
    per_method = ["time", "peak_memory", *ERRORS, "bulk_modulus", "shear_modulus", "c2222"]
    data = {k: np.full(shape, np.nan) for k in per_method}
    data["n_warnings"] = np.zeros(shape, np.int64)
    data["failed"] = np.zeros(shape, np.int8)
    geo = {k: np.full((len(dims), len(ns)), np.nan) for k in ("n_particles", "n_contacts")}
    geo["coordination"] = np.full((len(dims), len(ns)), np.nan)
    failures: list[dict[str, Any]] = []
    # warm-up (imports, first-call costs) on a tiny packing of every dimension, not timed
    for d in dims if warmup else ():
        tiny = make_packing(50, d, None if z is None else z.get(d), seed)
        for label in methods:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    measure(tiny, LinearContactLaw.from_ratio(kn, 0.1), label, memory=False)
                except GranmodError:
                    pass
    for i, d in enumerate(dims):
        for j, n in enumerate(ns):
            if n not in sizes[d]:
                continue
            packing = make_packing(n, d, None if z is None else z.get(d), seed)
            geo["n_particles"][i, j] = packing.n_particles
            geo["n_contacts"][i, j] = packing.n_contacts
            geo["coordination"][i, j] = packing.coordination
            for r_, ratio in enumerate(ratios):
                law = LinearContactLaw.from_ratio(kn, ratio)
                ref = None
                for m_, label in enumerate(methods):
                    cap = (max_n or {}).get(f"{label}@{d}", (max_n or {}).get(label))
                    if cap is not None and n > cap:
                        continue
                    idx = (i, j, r_, m_)
                    try:
                        ds, t, mem, nw = measure(packing, law, label, memory=memory)
                    except GranmodError as exc:
                        data["failed"][idx] = 1
                        failures.append(
                            {"dim": d, "n": n, "ks_kn": ratio, "method": label, "error": str(exc)}
                        )
                        if label == "discrete":
                            break
                        continue
                    if label == "discrete":
                        ref = ds
                    data["time"][idx], data["peak_memory"][idx] = t, mem
                    data["n_warnings"][idx] = nw
                    for key, v in _moduli(ds).items():
                        data[key][idx] = v
                    if ref is not None:
                        for key, v in errors_against(ds, ref).items():
                            data[key][idx] = v
                    if progress:
                        progress(
                            f"{d}D N={packing.n_particles} Ks/Kn={ratio:g} {label}: {t:.3g} s, "
                            f"{mem:.1f} MiB, error {data['stiffness_error'][idx]:.3g}"
                        )
                    del ds
    coords = {"dim": dims, "n_target": ns, "ks_kn": ratios, "method_label": methods}
    out = xr.Dataset(coords=coords)
    for name, values in data.items():
        out[name] = (("dim", "n_target", "ks_kn", "method_label"), values)
    for name, per_size in geo.items():
        out[name] = (("dim", "n_target"), per_size)
    for var_name in out.data_vars:
        long_name, unit = _LONG[str(var_name)]
        out[var_name].attrs.update(
            long_name=long_name, units=unit if unit != "stiffness" else "Kn"
        )
    out["method_label"].attrs["long_name"] = (
        "method label (cluster<k>: cluster estimate of order k)"
    )
    out["ks_kn"].attrs.update(long_name="Ks/Kn", units="1")
    out["n_target"].attrs.update(long_name="requested number of particles", units="1")
    from . import __version__

    out.attrs.update(
        title="granmod speed-accuracy trade study",
        packings="granmod.synthetic.lattice_network",
        seed=seed,
        kn=kn,
        methods=json.dumps({m: METHOD_SPECS[m] for m in methods}),
        failures=json.dumps(failures),
        machine=f"{platform.machine()}, {_cpu_count()} cores",
        date=time.strftime("%Y-%m-%d"),
        granmod_version=__version__,
    )
    return out


def _cpu_count() -> int:
    import os

    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


# ------------------------------------------------------------------------------ analysis
def fit_exponents(ds: xr.Dataset, dim: int, ks_kn: float, n_min: int = 10_000) -> dict[str, float]:
    """Exponent ``a`` of ``time ~ N^a`` per method, least squares in log-log for ``N >= n_min``.

    NaN where fewer than two sizes were measured. Below about 10^4 particles fixed costs
    (dataset building, Python overhead) dominate and flatten the curves, hence the default.
    """
    sub = ds.sel(dim=dim, ks_kn=ks_kn)
    out = {}
    for m in sub["method_label"].values:
        n = sub["n_particles"].values
        t = sub["time"].sel(method_label=m).values
        ok = np.isfinite(t) & np.isfinite(n) & (n >= n_min) & (t > 0)
        out[str(m)] = (
            float(np.polyfit(np.log(n[ok]), np.log(t[ok]), 1)[0]) if ok.sum() >= 2 else math.nan
        )
    return out


def _style(method: str) -> dict[str, Any]:
    return {"color": method_color(method), "marker": method_marker(method)}


def _label(method: str) -> str:
    return method_label(method, short=True)


def pareto_figure(
    ds: xr.Dataset,
    path: str | Path,
    *,
    ks_kn: float = 0.1,
    error: str = "stiffness_error",
    dims: Iterable[int] | None = None,
) -> Path:
    """Error against time, one curve per method (points labelled with N), one panel per dim.

    The discrete method (error 0) is drawn as vertical lines at its times.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dims = list(ds["dim"].values if dims is None else dims)
    fig, axes = plt.subplots(1, len(dims), figsize=(6.4 * len(dims) + 1.6, 5.0), squeeze=False)
    for ax, d in zip(axes[0], dims, strict=True):
        sub = ds.sel(dim=d, ks_kn=ks_kn)
        nn = sub["n_particles"].values
        discrete: tuple[np.ndarray, np.ndarray] | None = None
        for m in sub["method_label"].values:
            t = sub["time"].sel(method_label=m).values
            e = np.abs(sub[error].sel(method_label=m).values)
            ok = np.isfinite(t)
            if not ok.any():
                continue
            if m == "discrete":
                for k, tt in enumerate(t[ok]):
                    lab = "discrete (exact): time at N" if k == 0 else None
                    ax.axvline(tt, color="k", lw=0.8, ls=":", label=lab)
                discrete = (t[ok], nn[ok])
                continue
            ok &= np.isfinite(e) & (e > 0)
            ax.plot(t[ok], e[ok], label=_label(str(m)), lw=1.2, ms=6, **_style(str(m)))
            for tt, ee, n in zip(t[ok], e[ok], nn[ok], strict=True):
                ax.annotate(
                    _fmt_n(n), (tt, ee), textcoords="offset points", xytext=(4, 3), fontsize=7
                )
        _log_axes(ax, fine_y=True)
        if discrete is not None:
            _label_vlines(ax, *discrete)
        ax.set_xlabel("wall time of the method (s)")
        ax.set_ylabel(_LONG[error][0].replace("relative", "rel.") + " (-)")
        ax.set_title(f"{d}D, Ks/Kn = {ks_kn:g}: error against time (labels: N)")
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="center right", title="method")
    fig.tight_layout(rect=(0, 0, 0.85, 1))
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _log_axes(ax: Any, fine_y: bool = False) -> None:
    """Log-log axes labelled at the decades (``fine_y``: y also at 2 and 5, plain numbers).

    An axis whose data span less than 1.5 decades (where the decades alone would leave one
    tick or none) is also labelled at 2 and 5. Call after plotting (it reads the limits).
    """
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    limits = (ax.get_xlim(), ax.get_ylim())
    for axis, (lo, hi), fine in zip((ax.xaxis, ax.yaxis), limits, (False, fine_y), strict=True):
        axis.set_minor_formatter(NullFormatter())
        if fine or (lo > 0 and math.log10(hi / lo) < 1.5):
            axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        else:
            axis.set_major_locator(LogLocator(base=10))


def _label_vlines(ax: Any, times: np.ndarray, ns: np.ndarray) -> None:
    """Label the discrete method's vertical lines with their N.

    At the bottom of the axes, stacked upwards where two lines are closer than the label
    width (so that they never overlap).
    """
    lo, hi = (math.log10(v) for v in ax.get_xlim())
    order = np.argsort(times)
    last_x, level = -1.0, 0
    for i in order:
        x = (math.log10(times[i]) - lo) / (hi - lo)  # axes fraction
        level = level + 1 if x - last_x < 0.025 else 0
        last_x = x
        ax.annotate(
            _fmt_n(ns[i]), (times[i], 0.01 + 0.1 * level), xycoords=("data", "axes fraction"),
            rotation=90, va="bottom", ha="right", fontsize=7,
        )  # fmt: skip


def _fmt_n(n: float) -> str:
    """``99960 -> '1e5'``, ``20164 -> '2.0e4'``."""
    e = math.floor(math.log10(n))
    m = round(n / 10**e, 1)
    if m >= 10:
        m, e = m / 10, e + 1
    return f"1e{e}" if abs(m - 1) < 0.05 else f"{m:.1f}e{e}"


def scaling_figure(
    ds: xr.Dataset, path: str | Path, *, ks_kn: float = 0.1, n_min: int = 10_000
) -> Path:
    """Time against N per method (log-log), fitted exponents ``a`` (N >= n_min) in the legend.

    A panel with fewer than two sizes N >= n_min shows no exponent and says so in its title
    (below about 10^4 particles fixed costs dominate: an exponent fitted there misleads).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dims = list(ds["dim"].values)
    fig, axes = plt.subplots(1, len(dims), figsize=(6.4 * len(dims), 6.4), squeeze=False)
    for ax, d in zip(axes[0], dims, strict=True):
        sub = ds.sel(dim=d, ks_kn=ks_kn)
        ex = fit_exponents(ds, int(d), ks_kn, n_min)
        n = sub["n_particles"].values
        for m in sub["method_label"].values:
            t = sub["time"].sel(method_label=m).values
            ok = np.isfinite(t) & np.isfinite(n)
            if not ok.any():
                continue
            a = ex[str(m)]
            lab = _label(str(m)) + ("" if math.isnan(a) else f"  (t ~ N^{a:.2f})")
            ax.plot(n[ok], t[ok], label=lab, lw=1.2, ms=6, **_style(str(m)))
        _log_axes(ax)
        ax.set_xlabel("number of particles N")
        ax.set_ylabel("wall time (s)")
        fit = (
            f"exponents fitted for N >= {_fmt_n(n_min)}"
            if any(math.isfinite(a) for a in ex.values())
            else f"no exponents: < 2 sizes N >= {_fmt_n(n_min)}"
        )
        ax.set_title(f"{d}D, Ks/Kn = {ks_kn:g}: time against N\n({fit})", fontsize=11)
        ax.grid(True, which="both", alpha=0.3)
        # below the axes, never over the curves
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def markdown_table(ds: xr.Dataset, *, ks_kn: float | None = None) -> str:
    """Markdown table: per dim, N, Ks/Kn and method the time, memory and errors (in %)."""
    rows = [
        "| dim | N | Ks/Kn | method | time (s) | peak mem (MiB) | C_voigt err (%) "
        "| K err (%) | G err (%) | C2222 err (%) | cell stress err (%) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ratios = ds["ks_kn"].values if ks_kn is None else [ks_kn]
    for d in ds["dim"].values:
        for nt in ds["n_target"].values:
            npart = ds["n_particles"].sel(dim=d, n_target=nt).values
            if not np.isfinite(npart):
                continue
            for r in ratios:
                for m in ds["method_label"].values:
                    s = ds.sel(dim=d, n_target=nt, ks_kn=r, method_label=m)
                    if not np.isfinite(s["time"].values):
                        continue
                    errs = [
                        f"{100 * float(s[k]):{'+' if k in _SIGNED else ''}.2f}" for k in ERRORS
                    ]
                    rows.append(
                        f"| {int(d)} | {int(npart)} | {float(r):g} | {_label(str(m))} | "
                        f"{float(s['time']):.3g} | {float(s['peak_memory']):.3g} | "
                        + " | ".join(errs)
                        + " |"
                    )
    return "\n".join(rows) + "\n"


def markdown_pivot(
    ds: xr.Dataset,
    var: str,
    dim: int,
    *,
    ks_kn: float | None = None,
    n_target: int | None = None,
    scale: float = 1.0,
    fmt: str = ".3g",
) -> str:
    """Markdown table of ``var``, one row per method.

    Columns are N (given ``ks_kn``) or Ks/Kn (given ``n_target``); values are multiplied by
    ``scale`` (100 for percent).
    """
    if (ks_kn is None) == (n_target is None):
        raise ParameterError("give exactly one of ks_kn and n_target")
    if ks_kn is not None:
        sub = ds.sel(dim=dim, ks_kn=ks_kn)
        ns = sub["n_particles"].values
        keep = np.isfinite(ns)
        cols = [f"N = {int(n)}" for n in ns[keep]]
        table = sub[var].values[keep].T  # (method, N)
    else:
        sub = ds.sel(dim=dim, n_target=n_target)
        cols = [f"Ks/Kn = {r:g}" for r in sub["ks_kn"].values]
        table = sub[var].values.T  # (method, ks_kn)
    rows = [
        "| method | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for m, vals in zip(sub["method_label"].values, table, strict=True):
        cells = ["" if not np.isfinite(v) else format(scale * v, fmt) for v in vals]
        rows.append(f"| {_label(str(m))} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def write_dataset(ds: xr.Dataset, path: str | Path) -> Path:
    """Write the study dataset to netCDF (compressed)."""
    path = Path(path)
    enc = {k: {"zlib": True, "complevel": 4} for k in ds.data_vars}
    ds.to_netcdf(path, encoding=enc)
    return path


# PLR0913: the workflow script's keywords, one per output
def main(  # noqa: PLR0913
    output: Mapping[str, str] | Any,
    *,
    sizes: Mapping[Any, Sequence[int]],
    ks_kn: Sequence[float] = (1e-3, 1e-2, 1e-1, 1.0),
    methods: Sequence[str] = DEFAULT_METHODS,
    figure_ks_kn: float = 0.1,
    seed: int = 0,
    max_n: Mapping[str, int] | None = None,
    memory: bool = True,
    progress: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """Run the study and write its outputs.

    The outputs are ``output.dataset`` (.nc), ``output.pareto`` and ``output.scaling``
    (.png) and ``output.table`` (.md) (attributes or mapping keys); ``progress`` as in
    :func:`run_study`.
    """

    def get(key: str) -> str:
        return output[key] if isinstance(output, Mapping) else getattr(output, key)

    ds = run_study(
        {int(d): list(v) for d, v in sizes.items()},
        ks_kn,
        methods,
        seed=seed,
        max_n=max_n,
        memory=memory,
        progress=progress,
    )
    write_dataset(ds, get("dataset"))
    pareto_figure(ds, get("pareto"), ks_kn=figure_ks_kn)
    scaling_figure(ds, get("scaling"), ks_kn=figure_ks_kn)
    Path(get("table")).write_text(markdown_table(ds))
    return ds


__all__ = [
    "DEFAULT_METHODS",
    "ERRORS",
    "METHOD_SPECS",
    "errors_against",
    "fit_exponents",
    "main",
    "make_packing",
    "markdown_pivot",
    "markdown_table",
    "measure",
    "pareto_figure",
    "run_study",
    "scaling_figure",
    "write_dataset",
]
