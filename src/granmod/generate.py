"""Random dense periodic packings of disks and spheres, and the presets of Table 1.

The generator places the particles of a size distribution at random in a square (cube) cell
whose size is fixed by the target void ratio, ``V = V_s (1 + e)``, and brings them to a
mechanically sensible state by minimising a soft harmonic overlap energy
``E = 1/2 sum_pairs max(0, R_a + R_b - |l|)^2`` with FIRE (Bitzek et al. 2006, with the
corrections of Guenole et al. 2020) on a periodic Verlet neighbour list:

* if the target density is above the jamming density of the configuration, the minimum is a
  jammed, slightly compressed state with small overlaps (packing B of the paper);
* otherwise the radii are inflated in steps until the configuration jams, the jamming point is
  bracketed by bisection (always restarting from the last jammed state), and the radii are
  set back to their true values: a jammed network opened affinely by a small gap (packing A).

A minimisation stops when the rms force per particle is below ``1e-3`` (``1e-2`` above 4000
particles) times the mean contact force, the largest force below ``1e-7``, or the energy
per particle below ``1e-12`` (unjammed). The FIRE steps and the Verlet cell list run in a
numba-compiled kernel (:mod:`granmod._fire`); without numba a numpy kernel repeats the
same arithmetic and gives the same packing bit for bit, ~10x slower.

Bonded contacts are then the ``M = round(z N / 2)`` pairs with the smallest relative gap
``(|l| - R_a - R_b) / (R_a + R_b)`` (an overlap is a negative gap): all touching or
overlapping pairs plus the nearest gaps when the target asks for more, or, when the
touching network alone exceeds the target, the touching pairs without their smallest
overlaps (the pairs that carry the least force). Every bonded gap and every overlap stays
within ``gap_tolerance``; what cannot be reached is refused with a :class:`GenerationError`.

Examples
--------
>>> from granmod.generate import SizeDistribution, generate_packing
>>> p = generate_packing(SizeDistribution.uniform(0.4, 0.6, 200), void_ratio=0.18,
...                      coordination=4.5, seed=1)
>>> round(p.attrs["nominal_void_ratio"], 6), round(p.coordination, 2)  # the targets
(0.18, 4.5)
>>> round(p.void_ratio, 4)  # the overlaps of the contacts counted once
0.1814
"""

from __future__ import annotations

import json
import math
import numbers
import re
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .contacts import OVERLAP_TOLERANCE, candidate_pairs
from .errors import GenerationError, GranmodWarning
from .packing import DEFAULT_GAP_TOLERANCE, Packing
from .periodic import wrap_into_cell

__all__ = [
    "DEFAULT_GAP_TOLERANCE",
    "PRESETS",
    "SizeDistribution",
    "generate_packing",
    "parse_radii",
    "preset",
]

#: Largest mean coordination the geometry allows (planar contact graph of disks; kissing
#: number of spheres). Targets above are refused before any work.
MAX_COORDINATION = {2: 6.0, 3: 12.0}
#: Solid fractions below which no random packing of the dimension jams (well below the
#: random close packing of monodisperse spheres, 0.64, and disks, 0.84): the compression
#: starts no lower than this.
_LOW_JAMMING = {2: 0.78, 3: 0.58}
#: Relative tolerances on the achieved void ratio and coordination (warning beyond).
VOID_RATIO_RTOL = 0.01
COORDINATION_RTOL = 0.02
#: Largest overlap (relative to ``R_a + R_b``) of a generated packing: a target denser than
#: the size distribution jams at is met only by compressing the jammed state, and beyond
#: this the "particles" overlap by more than a small-strain contact model describes (the
#: packing cannot be made). Refused whatever ``gap_tolerance`` allows. (Preset B, compressed
#: at its Table 1 void ratio, overlaps by up to ~0.04.)
MAX_OVERLAP = 0.10
#: Overlap from which a generated packing is valid but flagged with a warning.
WARN_OVERLAP = 0.05


# ---------------------------------------------------------------- size distributions
def _positive(field: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise GenerationError(f"{field} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise GenerationError(f"{field} must be a positive finite number, got {value!r}")
    return v


def _count(field: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, numbers.Real) and float(value).is_integer():
            value = int(float(value))
        else:
            raise GenerationError(f"{field} must be an integer, got {value!r}")
    if value < minimum:
        raise GenerationError(f"{field} must be at least {minimum}, got {value}")
    return int(value)


@dataclass(frozen=True)
class SizeDistribution:
    """The radii of a packing: a discrete list or a continuous law with a particle count.

    Sizes are **radii**, in the length unit of the packing (Table 1 of the paper says
    "diameter", but its areas and void ratios only add up for radii; docs/theory.md §2.4).

    Parameters
    ----------
    kind : {"discrete", "uniform", "lognormal"}
        The law.
    radii, counts : tuple
        ``discrete``: the distinct radii and the number of particles of each.
    low, high : float
        ``uniform``: radii uniform in ``[low, high]``.
    median, sigma : float
        ``lognormal``: ``R = median * exp(sigma * xi)``, ``xi`` standard normal.
    n : int
        Number of particles (the sum of ``counts`` for ``discrete``).

    Use the constructors :meth:`discrete`, :meth:`uniform` and :meth:`lognormal`.

    Examples
    --------
    >>> s = SizeDistribution.discrete({0.105: 60, 0.21: 84})
    >>> s.n, s.sample(np.random.default_rng(0))[[0, -1]].tolist()
    (144, [0.105, 0.21])
    """

    kind: str
    radii: tuple[float, ...] = ()
    counts: tuple[int, ...] = ()
    low: float = math.nan
    high: float = math.nan
    median: float = math.nan
    sigma: float = math.nan
    n: int = 0

    def __post_init__(self) -> None:
        if self.kind == "discrete":
            if len(self.radii) != len(self.counts) or not self.radii:
                raise GenerationError("radii: a discrete distribution needs radius:count pairs")
            radii = tuple(_positive("radius", r) for r in self.radii)
            counts = tuple(
                _count(f"count of radius {r}", c, 0)
                for r, c in zip(radii, self.counts, strict=True)
            )
            if len(set(radii)) != len(radii):
                raise GenerationError(f"radii: a radius is listed twice in {list(radii)}")
            object.__setattr__(self, "radii", radii)
            object.__setattr__(self, "counts", counts)
            object.__setattr__(self, "n", sum(counts))
        elif self.kind == "uniform":
            low, high = _positive("low", self.low), _positive("high", self.high)
            if high < low:
                raise GenerationError(f"high must be >= low, got low={low}, high={high}")
            object.__setattr__(self, "low", low)
            object.__setattr__(self, "high", high)
        elif self.kind == "lognormal":
            object.__setattr__(self, "median", _positive("median", self.median))
            sigma = float(self.sigma)
            if not math.isfinite(sigma) or sigma < 0 or sigma > 1.5:
                raise GenerationError(f"sigma must be in [0, 1.5], got {self.sigma!r}")
            object.__setattr__(self, "sigma", sigma)
        else:
            raise GenerationError(
                f"kind must be 'discrete', 'uniform' or 'lognormal', got {self.kind!r}"
            )
        object.__setattr__(self, "n", _count("n (number of particles)", self.n, 2))

    @classmethod
    def discrete(cls, counts: Mapping[float, int]) -> SizeDistribution:
        """Given radii with their particle counts, e.g. ``{0.105: 60, 0.21: 84}``."""
        if not isinstance(counts, Mapping):
            raise GenerationError(f"radii: expected a mapping radius -> count, got {counts!r}")
        return cls("discrete", radii=tuple(counts.keys()), counts=tuple(counts.values()))

    @classmethod
    def uniform(cls, low: float, high: float, n: int) -> SizeDistribution:
        """``n`` radii uniform in ``[low, high]``."""
        return cls("uniform", low=low, high=high, n=n)

    @classmethod
    def lognormal(cls, median: float, sigma: float, n: int) -> SizeDistribution:
        """``n`` radii ``median * exp(sigma * xi)``, ``xi`` standard normal (``sigma <= 1.5``)."""
        return cls("lognormal", median=median, sigma=sigma, n=n)

    def sample(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """(n,) radii: the exact list for ``discrete`` (grouped, in the given order)."""
        if self.kind == "discrete":
            return np.repeat(np.asarray(self.radii, float), np.asarray(self.counts, np.int64))
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high, self.n)
        return self.median * np.exp(self.sigma * rng.standard_normal(self.n))

    def as_dict(self) -> dict[str, Any]:
        """JSON-able description (provenance)."""
        if self.kind == "discrete":
            return {"kind": "discrete", "radii": list(self.radii), "counts": list(self.counts)}
        if self.kind == "uniform":
            return {"kind": "uniform", "low": self.low, "high": self.high, "n": self.n}
        return {"kind": "lognormal", "median": self.median, "sigma": self.sigma, "n": self.n}


# C901: one parser of the whole size grammar, one error per malformed part
def parse_radii(spec: str) -> SizeDistribution:  # noqa: C901
    """Parse a size specification of the command line.

    ``"0.105:60,0.21:84"`` (radius:count pairs), ``"uniform:LOW,HIGH,N"`` or
    ``"lognormal:MEDIAN,SIGMA,N"``.

    Examples
    --------
    >>> parse_radii("0.105:60,0.21:84").counts
    (60, 84)
    >>> parse_radii("uniform:0.1,0.2,500").as_dict()
    {'kind': 'uniform', 'low': 0.1, 'high': 0.2, 'n': 500}
    """
    if not isinstance(spec, str) or not spec.strip():
        raise GenerationError(f"radii: empty size specification {spec!r}")
    s = spec.strip()
    m = re.fullmatch(r"(uniform|lognormal)\s*:(.*)", s, flags=re.IGNORECASE)
    if m:
        kind = m.group(1).lower()
        parts = [p.strip() for p in m.group(2).split(",")]
        names = ("LOW", "HIGH", "N") if kind == "uniform" else ("MEDIAN", "SIGMA", "N")
        if len(parts) != 3:
            raise GenerationError(f"radii: {kind} needs {kind}:{','.join(names)}, got {spec!r}")
        vals: list[float] = []
        for name, tok in zip(names[:2], parts[:2], strict=True):
            try:
                vals.append(float(tok))
            except ValueError:
                raise GenerationError(f"radii: bad {name} {tok!r} in {spec!r}") from None
        try:
            n = int(parts[2])
        except ValueError:
            raise GenerationError(f"radii: bad N {parts[2]!r} in {spec!r}") from None
        if kind == "uniform":
            return SizeDistribution.uniform(vals[0], vals[1], n)
        return SizeDistribution.lognormal(vals[0], vals[1], n)
    counts: dict[float, int] = {}
    for tok in s.split(","):
        tok = tok.strip()
        rc = tok.split(":")
        if len(rc) != 2:
            raise GenerationError(f"radii: bad token {tok!r} in {spec!r} (expected RADIUS:COUNT)")
        try:
            r = float(rc[0])
            c = int(rc[1])
        except ValueError:
            raise GenerationError(
                f"radii: bad token {tok!r} in {spec!r} (expected RADIUS:COUNT)"
            ) from None
        if not math.isfinite(r) or r <= 0 or c < 0:
            raise GenerationError(f"radii: bad token {tok!r} in {spec!r} (radius > 0, count >= 0)")
        if r in counts:
            raise GenerationError(f"radii: radius {rc[0]} listed twice in {spec!r}")
        counts[r] = c
    return SizeDistribution.discrete(counts)


# ------------------------------------------------------------- soft-disk minimiser
def _kernels() -> ModuleType:
    """The FIRE kernels (:mod:`granmod._fire`), imported when first run.

    numba's import then stays out of what only reads presets and size specifications
    (e.g. the workflow's config checks).
    """
    from . import _fire

    return _fire


class _System:
    """Soft harmonic particles in an orthogonal periodic box (internal units).

    Positions are kept unwrapped; the Verlet list stores pairs ``(a, b)`` with the image
    offset ``s L`` of ``b`` valid for the positions at the last build, and is rebuilt once a
    particle has moved more than half the skin since.
    """

    def __init__(
        self,
        x: NDArray[np.float64],
        radii: NDArray[np.float64],
        box: NDArray[np.float64],
        skin: float,
    ) -> None:
        self.x = np.ascontiguousarray(x, dtype=np.float64)
        self.r0 = radii
        self.r = radii.copy()
        self.box = box
        self.H = np.diag(box)
        self.skin = skin
        self.n_builds = 0
        self.work = np.zeros((2, *self.x.shape))  # scatter buffers of the force kernel
        self._build()

    def set_scale(self, g: float) -> None:
        """Radii ``g * R`` (the box is fixed); forces a rebuild."""
        self.r = self.r0 * g
        self._build()

    def _build(self) -> None:
        x, r, box = self.x, self.r, self.box
        _fire = _kernels()
        got = _fire.cell_pairs(x, box, r, self.skin) if _fire.USE_CELL_LIST else None
        if got is None:  # periodic KD-tree (small boxes, or no numba)
            wrap = np.floor(x / box)
            y = x - wrap * box
            cutoff = 2.0 * float(r.max()) + self.skin
            a, b, s = candidate_pairs(y, self.H, cutoff)
            sh = s + (wrap[a] - wrap[b]).astype(np.int64)  # image shift of b for unwrapped x
            dist = np.linalg.norm(x[b] + sh * box - x[a], axis=1)
            keep = dist < r[a] + r[b] + self.skin
            a, b, sh = a[keep], b[keep], sh[keep]
            order = np.lexsort((*sh.T[::-1], b, a))
            a, b, sh = a[order], b[order], sh[order]
        else:
            a, b, sh = got
        # Pairs are sorted by (a, b, shift), whichever search found them: the forces, summed
        # in this order, depend neither on the search nor on the skin (a pair beyond contact
        # adds exactly zero), and neighbouring pairs touch neighbouring memory.
        self.a = np.ascontiguousarray(a, dtype=np.int64)
        self.b = np.ascontiguousarray(b, dtype=np.int64)
        self.off = np.ascontiguousarray(sh * box, dtype=np.float64)
        self.rsum = r[self.a] + r[self.b]
        self.x_build = self.x.copy()
        self.n_builds += 1

    def forces(self, F: NDArray[np.float64]) -> tuple[float, float]:
        """Forces into ``F`` (N, d); returns the energy and the mean overlap."""
        return _kernels().forces(self.x, self.a, self.b, self.off, self.rsum, F, self.work)


def _spatial_order(x: NDArray[np.float64], box: NDArray[np.float64]) -> NDArray[np.int64]:
    """A permutation putting particles in Morton (Z-curve) order of cells about 1 wide.

    Neighbours then sit close in memory, which keeps the force kernel in cache at large N.
    """
    n, dim = x.shape
    bits = 10 if dim == 2 else 7
    m = np.minimum(np.maximum(np.floor(box).astype(np.int64), 1), 1 << bits)
    c = np.clip((x / box * m).astype(np.int64), 0, m - 1)
    code = np.zeros(n, dtype=np.int64)
    for bit in range(bits):
        for k in range(dim):
            code |= ((c[:, k] >> bit) & 1) << (bit * dim + k)
    return np.argsort(code, kind="stable")


_FIRE = {"dt_max": 0.2, "a0": 0.1, "f_a": 0.99}


def _fire_minimise(
    sys: _System,
    ftol: float,
    etol: float,
    max_iter: int,
    report: Callable[[float], None] | None = None,
) -> tuple[float, int]:
    """FIRE 2.0 minimisation of ``sys`` in place; returns (energy per particle, iterations).

    Stops when the largest force is below ``ftol``, the rms force per particle below
    ``_rtol(N)`` times the mean contact force (the mean overlap), or the energy per particle
    below ``etol`` (an unjammed state), or after ``max_iter`` steps.
    """
    n = sys.x.shape[0]
    v = np.zeros_like(sys.x)
    F = np.zeros_like(sys.x)
    E, mov = sys.forces(F)
    fs = np.array([0.05, _FIRE["a0"], E, mov])  # dt, alpha, energy, mean overlap
    ist = np.zeros(2, dtype=np.int64)  # steps with P > 0, iterations
    prm = np.array(
        [_FIRE["dt_max"], _FIRE["a0"], _FIRE["f_a"], ftol, etol, _rtol(n), float(max_iter)]
    )
    f0 = max(float(np.abs(F).max()), ftol)
    lim2 = (0.5 * sys.skin) ** 2
    it_stop = 100
    _fire = _kernels()
    while True:
        code = _fire.fire_run(
            sys.x,
            v,
            F,
            sys.work,
            fs,
            ist,
            sys.a,
            sys.b,
            sys.off,
            sys.rsum,
            sys.x_build,
            lim2,
            prm,
            it_stop,
        )
        if code == _fire.REBUILD:
            sys._build()
            fs[2], fs[3] = sys.forces(F)
        elif code == _fire.REPORT:
            if report is not None:
                fmax = float(np.abs(F).max())
                report(min(1.0, math.log(f0 / max(fmax, ftol)) / math.log(f0 / ftol)))
            it_stop += 100
        else:
            break
    return float(fs[2]) / n, int(ist[1])


#: Energy per particle (internal units: mean diameter 1, unit stiffness) above which a
#: minimised configuration counts as jammed (mean overlaps of order 1e-5 diameters).
_JAMMED_ENERGY = 1e-10
_FTOL = 1e-7
#: Relative residual: rms force per particle over the mean contact force.
_RTOL = 1e-3
#: ... relaxed to this above ``_RTOL_N`` particles: near jamming the last decade of the
#: residual costs ~3/4 of the FIRE steps (at 10^4 particles: 4.4-17.9 x 10^3 steps at 1e-3,
#: 2.4-4.8 x 10^3 at 1e-2) and changes neither the rattler fraction nor the touching
#: coordination by more than their sample-to-sample scatter (docs/benchmarks.md).
_RTOL_LARGE = 1e-2
_RTOL_N = 4000


def _rtol(n: int) -> float:
    """Relative force residual at which a minimisation of ``n`` particles stops."""
    return _RTOL if n <= _RTOL_N else _RTOL_LARGE


#: Energy per particle at which a minimisation stops as unjammed (well below
#: ``_JAMMED_ENERGY``: the decision is the same, the last decades are not spent).
_ETOL = 1e-12
_MAX_ITER = 20000
_SKIN = 0.3
#: Compression step (relative, in solid fraction) while searching for jamming, and the
#: bracket width at which the bisection stops.
_COMPRESS_STEP = 0.03
_BRACKET = 0.03


def _check_float(field: str, value: Any, lo: float, lo_open: bool = True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise GenerationError(f"{field} must be a number, got {value!r}") from None
    if not math.isfinite(v) or (v <= lo if lo_open else v < lo):
        rel = ">" if lo_open else ">="
        raise GenerationError(f"{field} must be finite and {rel} {lo}, got {value!r}")
    return v


class _Progress:
    def __init__(self, cb: Callable[[float], None] | None) -> None:
        self.cb, self.last = cb, 0.0

    def __call__(self, frac: float) -> None:
        frac = min(1.0, max(self.last, float(frac)))
        self.last = frac
        if self.cb is not None:
            self.cb(frac)

    def stage(self, lo: float, hi: float) -> Callable[[float], None]:
        return lambda f: self(lo + (hi - lo) * f)


def _jam(sys: _System, phi: float, dim: int, progress: _Progress) -> tuple[float, dict[str, Any]]:
    """Bring ``sys`` to a jammed state; returns the radius factor ``g`` of that state.

    ``g == 1``: jammed at the target density itself (compressed state). ``g > 1``: the
    configuration jams at ``phi g^d`` (the radii are then set back to their true values).
    """
    info: dict[str, Any] = {"fire_iterations": 0, "minimisations": 0}

    def relax(g: float, lo: float, hi: float) -> bool:
        sys.set_scale(g)
        e, it = _fire_minimise(sys, _FTOL, _ETOL, _MAX_ITER, progress.stage(lo, hi))
        info["fire_iterations"] += it
        info["minimisations"] += 1
        if it >= _MAX_ITER:
            info["unconverged"] = info.get("unconverged", 0) + 1
        progress(hi)
        return e > _JAMMED_ENERGY

    g_start = max(1.0, (_LOW_JAMMING[dim] / phi) ** (1.0 / dim))
    jammed = relax(g_start, 0.0, 0.6)
    if jammed and g_start == 1.0:
        info["state"] = "compressed"
        return 1.0, info
    saved = sys.x.copy()
    if jammed:  # jammed already at the low start: bracket between the target and it
        lo, hi = 1.0, g_start
    else:
        lo, g = g_start, g_start
        step = (1.0 + _COMPRESS_STEP) ** (1.0 / dim)
        frac = 0.6
        while True:
            g *= step
            frac += 0.5 * (0.8 - frac)
            if g**dim * phi > 1.0:
                raise GenerationError(
                    "radii: the configuration did not jam below solid fraction 1 "
                    "(the size distribution cannot be packed by this generator)"
                )
            if relax(g, frac, frac):
                hi = g
                saved = sys.x.copy()
                break
            lo = g
    frac = 0.8
    while hi**dim / lo**dim - 1.0 > _BRACKET * (1.0 + 1e-9):
        mid = math.sqrt(lo * hi)
        frac += 0.5 * (0.95 - frac)
        sys.x = saved.copy()
        if relax(mid, frac, frac):
            hi, saved = mid, sys.x.copy()
        else:
            lo = mid
    sys.x = saved
    if hi == 1.0:
        info["state"] = "compressed"
    else:
        info["state"] = "decompressed"
    info["jamming_solid_fraction"] = phi * hi**dim
    return hi, info


# C901, PLR0915: the generator's stages in order, each a few lines, with their checks
def generate_packing(  # noqa: C901, PLR0915
    sizes: SizeDistribution,
    *,
    void_ratio: float,
    coordination: float,
    dim: int = 2,
    seed: int = 0,
    gap_tolerance: float = DEFAULT_GAP_TOLERANCE,
    progress: Callable[[float], None] | None = None,
) -> Packing:
    """A random, jammed or nearly jammed periodic packing with a target e and z.

    Parameters
    ----------
    sizes : SizeDistribution
        Radii (length unit of the packing, e.g. mm).
    void_ratio : float
        Target void ratio (> 0), met exactly by the size of the square (cubic) cell,
        ``V = (1 + e) sum V_p`` with ``V_p`` the particle volumes: the nominal void ratio,
        which counts the volume of an overlap twice. The packing's
        :attr:`~granmod.packing.Packing.void_ratio` counts it once and is larger where the
        particles overlap (both are in ``attrs``).
    coordination : float
        Target coordination ``z = 2 M / N`` (>= 0); met to ``1 / N`` by the number of bonds
        ``M = round(z N / 2)``.
    dim : {2, 3}
        Disks or spheres.
    seed : int
        Seed of :func:`numpy.random.default_rng`; the same seed gives the same packing, bit
        for bit.
    gap_tolerance : float
        Largest bonded gap and largest overlap, relative to ``R_a + R_b`` (in ``[0, 1)``).
    progress : callable, optional
        Called now and then with the completed fraction in ``[0, 1]``.

    Returns
    -------
    Packing
        With ``attrs``: ``generator``, ``generator_parameters`` (JSON), ``seed``,
        ``target_void_ratio``, ``nominal_void_ratio`` (``V / sum V_p - 1``, what the target
        sets), ``void_ratio`` (overlaps counted once), ``target_coordination``,
        ``coordination``,
        ``state`` ("compressed": jammed at the target density; "decompressed": jammed at
        ``jamming_solid_fraction`` and opened to the target), ``max_overlap``,
        ``max_bonded_gap``, ``touching_coordination``, ``n_unbonded_overlaps`` and
        ``max_unbonded_overlap`` (overlapping pairs left without a bond when the target
        coordination is below the touching network's) and solver counts.

    Raises
    ------
    GenerationError
        Naming the field and value, and what is reachable, when the target cannot be met:
        among others a void ratio denser than the size distribution can be compressed to
        with overlaps below :data:`MAX_OVERLAP` (and ``gap_tolerance``).

    Warns
    -----
    GranmodWarning
        When the achieved void ratio or coordination is off by more than 1 % or 2 %, when
        overlaps exceed :data:`WARN_OVERLAP`, when overlapping pairs are left without a
        bond, or when a minimisation stopped at its iteration limit.
    """
    if not isinstance(sizes, SizeDistribution):
        raise GenerationError(f"sizes must be a SizeDistribution, got {type(sizes).__name__}")
    if isinstance(dim, bool) or dim not in (2, 3):
        raise GenerationError(f"dim must be 2 or 3, got {dim!r}")
    e = _check_float("void_ratio", void_ratio, 0.0)
    z = _check_float("coordination", coordination, 0.0, lo_open=False)
    tol = _check_float("gap_tolerance", gap_tolerance, 0.0, lo_open=False)
    if tol >= 1.0:
        raise GenerationError(f"gap_tolerance must be below 1, got {gap_tolerance!r}")
    seed = _count("seed", seed, 0)
    zmax = MAX_COORDINATION[dim]
    if z > zmax:
        raise GenerationError(
            f"coordination {z} is above what the geometry allows in {dim}D (z <= {zmax:g})"
        )
    phi = 1.0 / (1.0 + e)
    low = _LOW_JAMMING[dim]
    if phi * (1.0 + tol) ** dim < low:
        e_max = (1.0 + tol) ** dim / low - 1.0
        raise GenerationError(
            f"void_ratio {e} is too loose: random {dim}D packings jam above solid fraction "
            f"~{low}, so bonds would bridge gaps above gap_tolerance {tol}; "
            f"reachable void_ratio <= ~{e_max:.3g}"
        )
    params = {
        "sizes": sizes.as_dict(),
        "void_ratio": e,
        "coordination": z,
        "dim": dim,
        "seed": seed,
        "gap_tolerance": tol,
    }
    prog = _Progress(progress)
    prog(0.0)

    rng = np.random.default_rng(seed)
    radii = sizes.sample(rng)
    n = radii.shape[0]
    vs = float(np.sum(np.pi * radii**2 if dim == 2 else 4.0 / 3.0 * np.pi * radii**3))
    L = (vs * (1.0 + e)) ** (1.0 / dim)
    if 2.0 * float(radii.max()) * (1.0 + tol) >= L:
        raise GenerationError(
            f"sizes: the largest radius {radii.max():.4g} is too large for the cell "
            f"(L = {L:.4g}); use more particles"
        )
    D = 2.0 * float(radii.mean())  # internal length unit
    box = np.full(dim, L / D)
    x0 = rng.random((n, dim)) * box
    perm = _spatial_order(x0, box)  # internal order: neighbours close in memory
    sys = _System(x0[perm], radii[perm] / D, box, _SKIN)
    _, info = _jam(sys, phi, dim, prog)
    x_final = np.empty_like(sys.x)
    x_final[perm] = sys.x

    # true radii, positions wrapped into [0, L)
    H = np.diag(np.full(dim, L))
    pos, _ = wrap_into_cell(x_final / box * L, H)
    reach = 2.0 * float(radii.max()) * (1.0 + tol) * (1.0 + 1e-12)
    a, b, s = candidate_pairs(pos, H, reach)
    dist = np.linalg.norm(pos[b] + s * L - pos[a], axis=1)
    rel = dist / (radii[a] + radii[b]) - 1.0
    order = np.lexsort((*s.T[::-1], b, a, rel))
    a, b, s, rel = a[order], b[order], s[order], rel[order]
    max_overlap = float(max(0.0, -rel[0])) if rel.size else 0.0
    limit = min(tol, MAX_OVERLAP)
    if max_overlap > limit:
        # compressing the jammed state by (1 - overlap) per length: the void ratio at which
        # the largest overlap would be `limit`
        e_ok = (1.0 + e) / (1.0 - (max_overlap - limit)) ** dim - 1.0
        which = f"gap_tolerance {tol}" if tol <= MAX_OVERLAP else f"the limit {MAX_OVERLAP}"
        raise GenerationError(
            f"void_ratio {e} (solid fraction {phi:.3g}) is out of reach for this size "
            f"distribution in {dim}D: it jams looser, and the compressed state overlaps by "
            f"up to {max_overlap:.3g} x (R_a + R_b), above {which}; reachable void_ratio "
            f">= ~{e_ok:.3g} (solid fraction <= ~{1.0 / (1.0 + e_ok):.3g})"
        )
    within = int(np.count_nonzero(rel <= tol * (1.0 + 1e-12)))
    m = round(z * n / 2.0)
    if m > within:
        raise GenerationError(
            f"coordination {z} is not reachable at void_ratio {e}: only {within} pairs lie "
            f"within gap_tolerance {tol}, so z <= {2.0 * within / n:.4g}"
        )
    touching = int(np.count_nonzero(rel <= 0.0))
    # overlapping pairs left without a bond (the target z is below the touching network)
    unbonded = int(np.count_nonzero(rel[m:] < -OVERLAP_TOLERANCE))
    con = np.stack([a[:m], b[:m]], axis=1)
    shifts = s[:m]
    csort = np.lexsort((*shifts.T[::-1], con[:, 1], con[:, 0]))
    con, shifts = con[csort], shifts[csort]
    prog(1.0)

    z_ach = 2.0 * m / n
    attrs: dict[str, Any] = {
        "generator": "granmod.generate.generate_packing",
        "generator_parameters": json.dumps(params, sort_keys=True),
        "seed": seed,
        "target_void_ratio": e,
        "target_coordination": z,
        "state": info["state"],
        "jamming_solid_fraction": float(info.get("jamming_solid_fraction", phi)),
        "max_overlap": max_overlap,
        "max_bonded_gap": float(max(0.0, rel[m - 1])) if m else 0.0,
        "touching_coordination": 2.0 * touching / n,
        "n_unbonded_overlaps": unbonded,
        "max_unbonded_overlap": float(max(0.0, -rel[m])) if unbonded else 0.0,
        "fire_iterations": int(info["fire_iterations"]),
        "minimisations": int(info["minimisations"]),
        "unconverged_minimisations": int(info.get("unconverged", 0)),
    }
    p = Packing(pos, radii, H, con, shifts, gap_tolerance=tol, length_unit="mm", attrs=attrs)
    p.attrs["nominal_void_ratio"] = p.volume / float(p.particle_volumes.sum()) - 1.0
    p.attrs["void_ratio"] = p.void_ratio
    p.attrs["coordination"] = p.coordination
    if attrs["unconverged_minimisations"]:
        warnings.warn(
            f"{attrs['unconverged_minimisations']} energy minimisation(s) stopped at "
            f"{_MAX_ITER} FIRE steps before the force tolerance (a state close to jamming); "
            "the packing is valid but less relaxed",
            GranmodWarning,
            stacklevel=2,
        )
    if max_overlap > WARN_OVERLAP:
        warnings.warn(
            f"the packing overlaps by up to {max_overlap:.3g} x (R_a + R_b) (above "
            f"{WARN_OVERLAP:g}): the target void_ratio {e} is denser than where this size "
            f"distribution jams in {dim}D (state {info['state']})",
            GranmodWarning,
            stacklevel=2,
        )
    if unbonded:
        warnings.warn(
            f"{unbonded} overlapping pair(s) are left without a bond (overlap up to "
            f"{attrs['max_unbonded_overlap']:.3g} x (R_a + R_b)): the target coordination "
            f"{z:g} is below the touching network's {2.0 * touching / n:.4g}",
            GranmodWarning,
            stacklevel=2,
        )
    for what, target, got, rtol in (
        ("nominal void_ratio", e, p.attrs["nominal_void_ratio"], VOID_RATIO_RTOL),
        ("coordination", z, z_ach, COORDINATION_RTOL),
    ):
        if abs(got - target) > rtol * abs(target):
            warnings.warn(
                f"achieved {what} {got:.4g} differs from the target {target:.4g} by more "
                f"than {rtol:.0%} (N = {n})",
                GranmodWarning,
                stacklevel=2,
            )
    return p


# ----------------------------------------------------------------------- presets
#: Table 1 of Misra & Chang (sizes are radii in mm, docs/theory.md §2.4): keyword arguments of
#: :func:`generate_packing`.
PRESETS: dict[str, dict[str, Any]] = {
    "A": {
        "sizes": SizeDistribution.discrete({0.105: 60, 0.21: 84}),
        "void_ratio": 0.202,
        "coordination": 4.54,
        "dim": 2,
    },
    "B": {
        "sizes": SizeDistribution.discrete({0.10: 301, 0.12: 150, 0.15: 125}),
        "void_ratio": 0.153,
        "coordination": 4.80,
        "dim": 2,
    },
}


def preset(name: str, seed: int = 0, **overrides: Any) -> Packing:
    """Packing ``"A"`` or ``"B"`` of Table 1 of the paper (lengths in mm).

    Examples
    --------
    >>> p = preset("A", seed=1)
    >>> p.n_particles, p.n_contacts, round(p.void_ratio, 3)
    (144, 327, 0.202)
    """
    key = str(name).upper()
    if key not in PRESETS:
        raise GenerationError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    kw = PRESETS[key] | overrides
    p = generate_packing(seed=seed, **kw)
    p.attrs["preset"] = key
    return p
