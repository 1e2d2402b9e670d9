"""Packings of elastic grains at a target pressure: the periodic Hertz energy minimised.

Grains of one material (Young's modulus ``E``, Poisson's ratio ``nu``) interact through
the Hertz pair energy ``V = (8/15) E* sqrt(R*) delta^(5/2)`` of their overlaps ``delta``
(:func:`granmod.laws.hertz_energy`). :func:`compress_to_pressure` starts from a jammed
configuration of the soft-sphere generator (:mod:`granmod.generate`) and minimises the
enthalpy ``H = sum_c V(delta_c) + P V`` over the centres and the isotropic scale ``lambda``
of the periodic cell together: at its minimum the centres are in equilibrium and
``dH/d lambda = 0`` makes the mean stress ``P = (1/(d V)) sum_c F_c |l_c|`` the target (an
isotropic barostat at zero temperature). The minimiser is FIRE 2.0 with the cell's scale as
one more coordinate (compiled, :func:`granmod._fire.hertz_run`), which does not slow down
near jamming as L-BFGS does; an L-BFGS minimisation (:func:`scipy.optimize.minimize`) from
FIRE's result then checks the minimum against the complete pair list (and finishes it, should
FIRE stop at its step limit).

The contacts of the result are the overlapping pairs; the packing records the law and the
material (``contact_law``, ``young``, ``poisson``, ``young_unit``) so that
``granmod moduli --law hertz-mindlin`` reuses them, and the achieved pressure, void ratio,
coordination and rattlers.

Internally lengths are in mean diameters ``D`` and forces in ``E* D^2``, so the target is the
dimensionless ``p = P / (E* D^(3-d))`` (``P`` a stress in 3D, a force per length in 2D).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from . import _fire
from .contacts import candidate_pairs
from .errors import GenerationError
from .generate import _FIRE, _SKIN, SizeDistribution, _fire_minimise, _spatial_order, _System
from .laws import (
    MAX_HERTZ_OVERLAP,
    HertzMindlinLaw,
    hertz_energy,
    hertz_normal_force,
    reduced_radii,
)
from .packing import Packing

__all__ = ["PRESSURE_RTOL", "compress_to_pressure"]

#: Relative tolerance on the achieved pressure.
PRESSURE_RTOL = 1e-3
#: Solid fractions of the soft-sphere start, a little above random close packing.
_START_PHI = {2: 0.86, 3: 0.66}
#: Smallest reachable ``P / (E* D^(3-d))``: below it the overlaps (~ p^(2/3) D) come within a
#: few decades of round-off of the centres and the minimised state is not resolved.
MIN_REDUCED_PRESSURE = 1e-9
#: Largest relative change of the cell's scale in one minimisation (the pair list's margin).
_SCALE_STEP = 0.03
#: Largest move of a centre in one minimisation, in its smallest radius (the pair list's
#: margin is 10% of ``R_a + R_b``, so two centres moving 4.5% each cannot cross it).
_MOVE_STEP = 0.045
#: Force residual at which a minimisation stops, relative to the mean contact force.
_FORCE_RTOL = 1e-6
#: FIRE's force tolerance, in :data:`_FORCE_RTOL`: below one, so that the L-BFGS check that
#: follows starts converged.
_FIRE_MARGIN = 0.5
#: FIRE's largest time step, in ``1/sqrt(k)`` of the stiffest contact's ``k = dF/d delta``
#: (unit masses): 0.2 (the generator's) takes about three times the steps, 1.0 stalls.
_FIRE_DT_MAX = 0.5
#: Largest FIRE step of one generalised coordinate, in mean diameters.
_FIRE_MAX_MOVE = 0.02
#: FIRE steps before the L-BFGS minimisation takes over from where FIRE stopped.
_FIRE_MAX_ITER = 2_000_000


class _Hertz:
    """The periodic Hertz energy of spheres (disks) at a fixed orthogonal box (internal units)."""

    def __init__(self, radii: NDArray[np.float64], box: NDArray[np.float64]) -> None:
        self.r = radii
        self.box = box
        self.a = self.b = np.zeros(0, np.int64)
        self.off = np.zeros((0, box.size))

    def build(self, x: NDArray[np.float64]) -> None:
        """Pairs within ``(R_a + R_b)(1 + skin)`` of ``x`` (centres inside the box)."""
        H = np.diag(self.box)
        cutoff = 2.0 * float(self.r.max()) * 1.1
        a, b, s = candidate_pairs(x, H, cutoff)
        dist = np.linalg.norm(x[b] + s * self.box - x[a], axis=1)
        keep = dist < (self.r[a] + self.r[b]) * 1.1
        self.a, self.b, self.s = a[keep], b[keep], s[keep]
        self.off = self.s * self.box
        self.rsum = self.r[self.a] + self.r[self.b]
        self.rstar = reduced_radii(self.r[self.a], self.r[self.b])

    def overlaps(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        l_ = x[self.b] + self.off - x[self.a]
        dist = np.linalg.norm(l_, axis=1)
        return l_, dist, self.rsum - dist

    def energy_and_gradient(self, flat: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        x = flat.reshape(-1, self.box.size)
        l_, dist, delta = self.overlaps(x)
        on = delta > 0
        energy = float(np.sum(hertz_energy(delta, self.rstar, 1.0)))
        force = hertz_normal_force(delta, self.rstar, 1.0)  # compressive, along n from a to b
        fn = (force / np.where(on, dist, 1.0))[:, None] * l_
        n = x.shape[0]
        g = np.stack(
            [
                np.bincount(self.a, fn[:, k], n) - np.bincount(self.b, fn[:, k], n)
                for k in range(x.shape[1])
            ],
            axis=1,
        )
        return energy, g.ravel()

    def pressure(self, x: NDArray[np.float64]) -> tuple[float, float]:
        """(p, mean contact force) of ``x``: ``p = sum F |l| / (d V)``."""
        _, dist, delta = self.overlaps(x)
        force = hertz_normal_force(delta, self.rstar, 1.0)
        d = self.box.size
        mean_f = float(force[delta > 0].mean()) if np.any(delta > 0) else 0.0
        return float(np.sum(force * dist) / (d * np.prod(self.box))), mean_f


#: A pair list of the FIRE kernel: first and second centres, the second's image offset in
#: ``box0``, ``R_a + R_b``, and the Hertz prefactor ``F / delta^(3/2)`` (internal units).
_PairList = tuple[
    NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64],
    NDArray[np.float64],
]  # fmt: skip


def _fire_enthalpy(
    r: NDArray[np.float64],
    x: NDArray[np.float64],
    box0: NDArray[np.float64],
    lam: float,
    p_red: float,
    ftol: float,
    max_iter: int = _FIRE_MAX_ITER,
) -> tuple[NDArray[np.float64], float, int]:
    """FIRE 2.0 on the enthalpy ``H = U + p V`` of the centres and the cell's isotropic scale.

    The same unknowns as :func:`_enthalpy_minimise`: the scaled centres ``u = x / lambda``
    (in ``box0``) and ``t = sqrt(N) log(lambda)``, whose generalised force
    ``(sum F |l| - d p V) / sqrt(N)`` vanishes at the target pressure (a barostat on the
    Hertz forces, unit masses). The time step follows the stiffest contact,
    ``k = dF/d delta = (3/2) F / delta`` (or that of the target's mean force, if stiffer),
    re-read every 1000 steps: ``dt_max`` is :data:`_FIRE_DT_MAX` over ``sqrt(k)``. The pair
    list (cell list with the generator's skin) is rebuilt once a centre has moved by half the
    skin, the cell's change included. Stops when every generalised force is below ``ftol``
    or after ``max_iter`` steps. Returns the centres (inside ``box0 * lambda``), ``lambda``
    and the steps.
    """
    n, d = x.shape
    c = math.sqrt(n)
    V0 = float(np.prod(box0))
    u = x / lam
    v = np.zeros_like(u)
    G = np.zeros_like(u)
    box_norm = float(np.linalg.norm(box0))

    def cell_force(virial: float, lam: float) -> float:
        """The generalised force on ``t``, ``(sum F |l| - d p V) / sqrt(N)`` (as in the kernel)."""
        return (virial - d * p_red * V0 * lam**d) / c

    def build(u: NDArray[np.float64], lam: float) -> _PairList:
        box = box0 * lam
        pairs = _System(u * lam, r, box, _SKIN)
        shift = np.rint(pairs.off / box)
        kq = hertz_normal_force(1.0, reduced_radii(r[pairs.a], r[pairs.b]), 1.0)
        return pairs.a, pairs.b, np.ascontiguousarray(shift * box0), pairs.rsum, kq

    def stiffest(u: NDArray[np.float64], lam: float, pairs: _PairList) -> float:
        a, b, off0, rsum, kq = pairs
        delta = rsum - lam * np.linalg.norm(u[b] - u[a] + off0, axis=1)
        on = delta > 0
        k_now = float(np.max(1.5 * kq[on] * np.sqrt(delta[on]))) if on.any() else 0.0
        return max(k_now, k_target)

    # the stiffness of a contact carrying the target's mean force (R* = 1/4)
    f_target = ftol / (_FIRE_MARGIN * _FORCE_RTOL)
    k_target = 1.5 * float(hertz_normal_force(1.0, 0.25, 1.0)) ** (2.0 / 3.0) * f_target ** (1 / 3)
    u = u - np.floor(u / box0) * box0
    pairs = build(u, lam)
    _, vir, fmean = _fire.hertz_forces(u, lam, *pairs, G)
    gt = cell_force(vir, lam)
    tau = 1.0 / math.sqrt(stiffest(u, lam, pairs))
    fs = np.array([0.25 * _FIRE_DT_MAX * tau, _FIRE["a0"], c * math.log(lam), gt, fmean, 0.0, lam])
    ist = np.zeros(2, dtype=np.int64)
    prm = np.array(
        [
            _FIRE_DT_MAX * tau,
            _fire.DT_MIN * tau,
            _FIRE["a0"],
            _FIRE["f_a"],
            ftol,
            p_red,
            V0,
            c,
            _FIRE_MAX_MOVE,
            _SKIN,
            box_norm,
            float(max_iter),
        ]
    )
    ub = u.copy()
    it_stop = 1000
    while True:
        code = _fire.hertz_run(u, v, G, fs, ist, *pairs, ub, prm, it_stop)
        lam = math.exp(float(fs[2]) / c)
        if code == _fire.REBUILD:
            u -= np.floor(u / box0) * box0
            pairs = build(u, lam)
            ub = u.copy()
            fs[6] = lam
            _, vir, fs[4] = _fire.hertz_forces(u, lam, *pairs, G)
            fs[3] = cell_force(vir, lam)
        elif code == _fire.REPORT:
            tau = 1.0 / math.sqrt(stiffest(u, lam, pairs))
            prm[0], prm[1] = _FIRE_DT_MAX * tau, _fire.DT_MIN * tau
            fs[0] = min(fs[0], prm[0])
            it_stop += 1000
        else:
            break
    box = box0 * lam
    x_new = u * lam
    return x_new - np.floor(x_new / box) * box, lam, int(ist[1])


def _enthalpy_minimise(
    sys: _Hertz, x: NDArray[np.float64], box0: NDArray[np.float64], p_red: float, f_scale: float
) -> tuple[NDArray[np.float64], float, int]:
    """Minimise ``H = U + p V`` over the centres and the cell's isotropic scale ``lambda``.

    ``x`` (inside ``box0 * lambda``) and the cell scale ``sys.box / box0`` are the start. The
    unknowns are ``y = x / lambda`` (in ``box0``) and ``t = sqrt(N) log(lambda)`` (scaled so
    that its stiffness ``~ sum Kn |l|^2`` is of the order of a centre's ``~ z Kn``). At the
    minimum ``dH/d lambda = 0``: the virial pressure ``sum F |l| / (d V)`` is ``p``, and the
    centres are in equilibrium. The pair list is rebuilt until the minimum moved less than
    the list's margin. Returns the centres, ``lambda`` and the iterations.
    """
    n, d = x.shape
    V0 = float(np.prod(box0))
    c = math.sqrt(n)
    lam = float(sys.box[0] / box0[0])
    total = 0
    for _ in range(200):
        sys.box = box0 * lam
        sys.build(x)

        def fun(v: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            lm = math.exp(v[-1] / c)
            sys.box = box0 * lm
            sys.off = sys.s * sys.box
            xs = v[:-1].reshape(n, d) * lm
            energy, grad = sys.energy_and_gradient(xs.ravel())
            _, dist, delta = sys.overlaps(xs)
            virial = float(np.sum(hertz_normal_force(delta, sys.rstar, 1.0) * dist))
            vol = V0 * lm**d
            return energy + p_red * vol, np.append(grad * lm, (d * p_red * vol - virial) / c)

        v0 = np.append((x / lam).ravel(), c * math.log(lam))
        # the pair list holds while no centre moves by more than half its margin and the
        # cell's scale stays within a few per cent: bounds, and a new list after each round
        t_range = (
            c * math.log(lam * (1.0 - _SCALE_STEP)),
            c * math.log(lam * (1.0 + _SCALE_STEP)),
        )
        step = _MOVE_STEP * float(sys.r.min()) / lam
        bounds = [(v - step, v + step) for v in v0[:-1]] + [t_range]
        res = minimize(
            fun,
            v0,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": 50000, "gtol": _FORCE_RTOL * f_scale, "ftol": 0.0, "maxcor": 20},
        )
        total += int(res.nit)
        lam = math.exp(float(res.x[-1]) / c)
        box = box0 * lam
        x_new = res.x[:-1].reshape(n, d) * lam
        x = x_new - np.floor(x_new / box) * box
        # a minimum of the listed pairs' enthalpy is one of the whole enthalpy when no pair
        # outside the list overlaps there
        listed = set(zip(sys.a.tolist(), sys.b.tolist(), map(tuple, sys.s.tolist()), strict=True))
        sys.box = box
        sys.build(x)
        _, _, delta = sys.overlaps(x)
        on = np.flatnonzero(delta > 0)
        new = {(int(sys.a[k]), int(sys.b[k]), tuple(sys.s[k].tolist())) for k in on}
        lo, hi = np.array(bounds).T
        free = bool(np.all((res.x > lo + 1e-9 * step) & (res.x < hi - 1e-9 * step)))
        if free and new <= listed:  # not held by a bound of this round either
            break
    sys.box = box0 * lam
    sys.build(x)
    return x, lam, total


def compress_to_pressure(
    sizes: SizeDistribution,
    *,
    pressure: float,
    young: float,
    poisson: float,
    dim: int = 3,
    seed: int = 0,
    young_unit: str = "MPa",
    progress: Callable[[float], None] | None = None,
) -> Packing:
    """A periodic packing of Hertzian grains at mean stress ``pressure``.

    Parameters
    ----------
    sizes : SizeDistribution
        Radii (length unit ``mm``).
    pressure : float
        Target mean stress ``P`` (> 0), in ``young_unit`` (3D) or ``young_unit*mm`` (2D,
        a force per length).
    young, poisson : float
        The grains' material (:class:`granmod.laws.HertzMindlinLaw`).
    dim : {2, 3}
        Disks or spheres.
    seed : int
        Seed of the random start.
    young_unit : str
        Unit of ``young`` and ``pressure``.
    progress : callable, optional
        Called with the completed fraction.

    Returns
    -------
    Packing
        Contacts: the overlapping pairs. ``attrs``: the law (``contact_law``, ``young``,
        ``poisson``, ``young_unit``), ``target_pressure``, ``pressure``, ``void_ratio``,
        ``coordination``, ``n_rattlers``, ``coordination_without_rattlers``,
        ``max_relative_overlap`` (``delta / R*``), ``generator``, ``generator_parameters``.

    Raises
    ------
    GenerationError
        A pressure out of reach: so high that overlaps exceed ``0.1 R*`` (outside Hertz
        theory), so low that the overlaps are not resolved, or not met to
        :data:`PRESSURE_RTOL` in the allowed iterations.
    """
    law = HertzMindlinLaw(young, poisson, unit=young_unit)
    if isinstance(dim, bool) or dim not in (2, 3):
        raise GenerationError(f"dim must be 2 or 3, got {dim!r}")
    try:
        target = float(pressure)
    except (TypeError, ValueError):
        raise GenerationError(f"pressure must be a number, got {pressure!r}") from None
    if not (math.isfinite(target) and target > 0):
        raise GenerationError(f"pressure must be positive and finite, got {pressure!r}")
    rng = np.random.default_rng(int(seed))
    radii = sizes.sample(rng)
    D = 2.0 * float(radii.mean())
    p_red = _reduced_pressure(target, law, D, dim)
    r = radii / D
    x, box0 = _soft_start(r, dim, rng)
    report = progress or (lambda f: None)
    report(0.1)
    # the minimum of the enthalpy U + P V over the centres and the cell's scale is the
    # packing in equilibrium at the pressure P; F ~ pi p / (phi z) sets the force scale
    f_scale = p_red * math.pi / (_START_PHI[dim] * 2 * dim)
    ftol = _FORCE_RTOL * f_scale
    x_fire, lam_fire, fire_iters = _fire_enthalpy(
        r, x, box0, 1.0, p_red, _FIRE_MARGIN * ftol, _FIRE_MAX_ITER
    )
    x_now, lam, iters = _enthalpy_minimise(
        _Hertz(r, box0 * lam_fire), x_fire, box0, p_red, f_scale
    )
    iters += fire_iters
    report(0.9)
    final = _Hertz(r, box0 * lam)
    final.build(x_now)
    p_now, _ = final.pressure(x_now)
    achieved = p_now * law.estar * D ** (3 - dim)
    if not abs(p_now / p_red - 1.0) <= PRESSURE_RTOL:
        raise GenerationError(
            f"pressure {target!r} {law.unit}: reached {achieved:.6g} at the enthalpy minimum, "
            f"not within {PRESSURE_RTOL:g} (no jammed state at this pressure?)"
        )
    params = {
        "sizes": sizes.as_dict(),
        "pressure": target,
        "young": law.young,
        "poisson": law.poisson,
        "young_unit": young_unit,
        "dim": dim,
        "seed": int(seed),
    }
    attrs: dict[str, Any] = {
        "generator": "granmod.pressure.compress_to_pressure",
        "generator_parameters": json.dumps(params, sort_keys=True),
        "seed": int(seed),
        **law.as_attrs(),
        "target_pressure": target,
        "pressure": achieved,
        "pressure_unit": young_unit if dim == 3 else f"{young_unit}*mm",
        "minimiser_iterations": iters,
    }
    p = _overlap_packing(final, x_now, D, radii, attrs)
    report(1.0)
    return p


def _reduced_pressure(target: float, law: HertzMindlinLaw, D: float, dim: int) -> float:
    """``P / (E* D^(3-d))``, refused before any work where Hertz theory cannot reach it.

    Too low: overlaps ``~ (P/E*)^(2/3) D`` below the centres' round-off. Too high: the mean
    contact force of a packing at solid fraction ``~phi_J`` with ``z ~ 2d`` contacts is
    ``F ~ p pi / (phi z)`` (``D = 1``), with overlap ``delta = (3 F / 2)^(2/3)`` for
    ``R* = 1/4``, above :data:`MAX_HERTZ_OVERLAP` (twice, to leave the final check its
    margin).
    """
    p_red = target / (law.estar * D ** (3 - dim))
    if p_red < MIN_REDUCED_PRESSURE:
        raise GenerationError(
            f"pressure {target!r} {law.unit} is P/E* = {p_red:.3g} (E* = {law.estar:.6g}), "
            f"below {MIN_REDUCED_PRESSURE:g}: overlaps ~ (P/E*)^(2/3) D are not resolved"
        )
    f_est = p_red * math.pi / (_START_PHI[dim] * 2 * dim)
    rel_est = 4.0 * (1.5 * f_est) ** (2.0 / 3.0)
    if rel_est > 2.0 * MAX_HERTZ_OVERLAP:
        raise GenerationError(
            f"pressure {target!r} {law.unit} is out of reach: P/E* = {p_red:.3g} gives "
            f"overlaps of ~{rel_est:.2g} R*, above {MAX_HERTZ_OVERLAP} R* (outside Hertz's "
            "small-contact theory)"
        )
    return p_red


def _soft_start(
    r: NDArray[np.float64], dim: int, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A jammed soft-sphere state (FIRE) of radii ``r`` at :data:`_START_PHI`, and its box."""
    n = r.size
    vs = float(np.sum(np.pi * r**2 if dim == 2 else 4.0 / 3.0 * np.pi * r**3))
    box0 = np.full(dim, (vs / _START_PHI[dim]) ** (1.0 / dim))
    x0 = rng.random((n, dim)) * box0
    perm = _spatial_order(x0, box0)
    soft = _System(x0[perm], r[perm], box0, _SKIN)
    _fire_minimise(soft, 1e-7, 1e-12, 20000)
    x = np.empty_like(soft.x)
    x[perm] = soft.x
    return x - np.floor(x / box0) * box0, box0


def _overlap_packing(
    final: _Hertz,
    x: NDArray[np.float64],
    D: float,
    radii: NDArray[np.float64],
    attrs: dict[str, Any],
) -> Packing:
    """The packing in the user's lengths (mm): contacts are the overlapping pairs of ``final``.

    Refused where an overlap exceeds :data:`MAX_HERTZ_OVERLAP` ``R*``; ``attrs`` gain
    ``max_relative_overlap`` and the packing's summary (void ratio, coordination, rattlers).
    """
    _, _, delta = final.overlaps(x)
    on = delta > 0
    rstar = reduced_radii(final.r[final.a], final.r[final.b])
    rel = float((delta[on] / rstar[on]).max()) if on.any() else 0.0
    if rel > MAX_HERTZ_OVERLAP:
        raise GenerationError(
            f"pressure {attrs['target_pressure']!r} {attrs['young_unit']} is out of reach: "
            f"overlaps up to {rel:.3g} R*, above {MAX_HERTZ_OVERLAP} R* (outside Hertz's "
            "small-contact theory)"
        )
    con = np.stack([final.a[on], final.b[on]], axis=1)
    shifts = final.s[on]
    order = np.lexsort((*shifts.T[::-1], con[:, 1], con[:, 0]))
    p = Packing(
        x * D,
        radii,
        np.diag(final.box * D),
        con[order],
        shifts[order],
        gap_tolerance=max(0.25, 2.0 * rel),
        length_unit="mm",
        attrs={**attrs, "max_relative_overlap": rel},
    )
    summary = p.summary()
    for key in ("void_ratio", "coordination", "n_rattlers", "coordination_without_rattlers"):
        p.attrs[key] = summary[key]
    return p
