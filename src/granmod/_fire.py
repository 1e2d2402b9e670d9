"""FIRE minimisation on a Verlet list: compiled and numpy kernels.

Soft harmonic particles at a fixed box (the generator, :mod:`granmod.generate`), and Hertz
grains with the cell's isotropic scale as one more coordinate (the enthalpy ``U + p V`` of
:mod:`granmod.pressure`: :func:`hertz_run`, whose interpreted twin is its own Python source,
run without numba).

The harmonic kernels come in two implementations of the same arithmetic, operation for
operation, so that a packing is the same bit for bit with and without numba:

* every sum is a left-to-right sum in C order (numpy: ``np.cumsum(...)[-1]``, which
  accumulates sequentially; numba: a plain loop);
* the force on a particle is accumulated from zero in pair order, ``+f`` on ``b`` then
  ``-f`` on ``a`` for each pair (numpy: ``np.bincount`` with weights on the interleaved
  indices, which adds sequentially; numba: one loop);
* no fused multiply-add (numba compiles without ``fastmath``) and no BLAS.

The numba kernels run whole stretches of FIRE steps without returning to Python: they stop to
have the Verlet list rebuilt, to report progress, or when converged. ``GRANMOD_NO_NUMBA=1``
forces the numpy (interpreted) kernels.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

try:  # pragma: no cover - exercised by whichever is installed
    if os.environ.get("GRANMOD_NO_NUMBA", "") not in ("", "0"):
        raise ImportError("numba disabled by GRANMOD_NO_NUMBA")
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None  # type: ignore[assignment]
    HAVE_NUMBA = False

#: Return codes of :func:`fire_run`.
DONE, LIMIT, REBUILD, REPORT = 0, 1, 2, 3
#: Verlet lists by a compiled cell list (else the periodic KD-tree of contacts.py).
USE_CELL_LIST = True
#: FIRE 2.0 parameters (Guenole et al. 2020).
DT_MIN, N_DELAY, F_INC, F_DEC, MAX_MOVE = 2e-3, 5, 1.1, 0.5, 0.1


# ------------------------------------------------------------------------ numpy kernel
def _seqsum(a: NDArray[np.float64]) -> float:
    """Left-to-right sum in C order (``np.add.accumulate`` does not use pairwise sums)."""
    r = a.ravel()
    return float(np.cumsum(r)[-1]) if r.size else 0.0


def _forces_np(
    x: NDArray[np.float64],
    a: NDArray[np.int64],
    b: NDArray[np.int64],
    off: NDArray[np.float64],
    rsum: NDArray[np.float64],
    F: NDArray[np.float64],
    W: NDArray[np.float64],
) -> tuple[float, float]:
    n, d = x.shape
    dx = (x[b] - x[a]) + off
    s = dx[:, 0] * dx[:, 0]
    for k in range(1, d):
        s = s + dx[:, k] * dx[:, k]
    dist = np.sqrt(s)
    ov = rsum - dist
    ov = np.where(ov > 0.0, ov, 0.0)
    n_touch = int(np.count_nonzero(ov))
    mov = _seqsum(ov) / n_touch if n_touch else 0.0
    e = 0.5 * _seqsum(ov * ov)
    w = ov / dist
    idx = np.stack([b, a], axis=1).ravel()  # pair order, b before a
    for k in range(d):
        f = dx[:, k] * w
        F[:, k] = np.bincount(idx, np.stack([f, -f], axis=1).ravel(), n)
    return e, mov


def _moved_np(x: NDArray[np.float64], xb: NDArray[np.float64], lim2: float) -> bool:
    u = x - xb
    s = u[:, 0] * u[:, 0]
    for k in range(1, x.shape[1]):
        s = s + u[:, k] * u[:, k]
    return bool(s.max() > lim2)


def _fire_adapt(
    power: float, n_pos: int, dt: float, alpha: float, dt_max: float, dt_min: float,
    a0: float, f_a: float,
) -> tuple[int, float, float, bool]:  # fmt: skip
    """FIRE's rule after a step of ``power = F . v``: ``(n_pos, dt, alpha, restart)``.

    Bitzek et al. 2006. Downhill (``power > 0``) for more than ``N_DELAY`` steps in a row:
    the time step grows by ``F_INC`` (to ``dt_max``) and the mixing ``alpha`` shrinks by
    ``f_a``; uphill: the step shrinks by ``F_DEC`` (to ``dt_min``), ``alpha`` goes back to
    ``a0`` and the caller restarts (half a step back, velocities zeroed). Shared by every
    FIRE kernel here (compiled and interpreted), scalar arithmetic only, so that they stay
    bit for bit alike.
    """
    if power > 0.0:
        n_pos += 1
        if n_pos > N_DELAY:
            dt = min(dt * F_INC, dt_max)
            alpha = alpha * f_a
        return n_pos, dt, alpha, False
    return 0, max(dt * F_DEC, dt_min), a0, True


# PLR0913: numba-shaped kernel (numpy twin of _run_nb): arrays passed one by one
def _run_np(x, v, F, W, fs, ist, a, b, off, rsum, xb, lim2, prm, it_stop):  # noqa: PLR0913
    n = x.shape[0]
    dt, alpha, E, mov = fs[0], fs[1], fs[2], fs[3]
    n_pos, it = int(ist[0]), int(ist[1])
    dt_max, a0, f_a, ftol, etol, rtol, max_iter = prm
    code = DONE
    while True:
        if it > 0:
            if float(np.abs(F).max()) < ftol or E / n < etol:
                code = DONE
                break
            if it % 10 == 0 and math.sqrt(_seqsum(F * F) / n) < rtol * mov:
                code = DONE
                break
        if it >= max_iter:
            code = LIMIT
            break
        if it >= it_stop:
            code = REPORT
            break
        it += 1
        n_pos, dt, alpha, restart = _fire_adapt(
            _seqsum(F * v), n_pos, dt, alpha, dt_max, DT_MIN, a0, f_a
        )
        if restart:
            x -= (0.5 * dt) * v
            v[:] = 0.0
        v += dt * F
        vn = math.sqrt(_seqsum(v * v))
        fn = math.sqrt(_seqsum(F * F))
        if fn > 0.0:
            v *= 1.0 - alpha
            v += (alpha * vn / fn) * F
        step = dt * v
        big = float(np.abs(step).max())
        if big > MAX_MOVE:
            step *= MAX_MOVE / big
        x += step
        if _moved_np(x, xb, lim2):
            code = REBUILD
            break
        E, mov = _forces_np(x, a, b, off, rsum, F, W)
    fs[0], fs[1], fs[2], fs[3] = dt, alpha, E, mov
    ist[0], ist[1] = n_pos, it
    return code


# ------------------------------------------------------------------------ numba kernel
def _forces_nb(x, a, b, off, rsum, F, W):
    d = x.shape[1]
    p = a.shape[0]
    F[:] = 0.0
    dx = np.empty(d)
    e = 0.0
    so = 0.0
    n_touch = 0
    for q in range(p):
        i, j = a[q], b[q]
        s = 0.0
        for k in range(d):
            dx[k] = (x[j, k] - x[i, k]) + off[q, k]
            if k == 0:
                s = dx[0] * dx[0]
            else:
                s = s + dx[k] * dx[k]
        rs = rsum[q]
        if not s < rs * rs:  # no contact: adds exactly zero (the numpy kernel adds the zeros)
            continue
        dist = math.sqrt(s)
        ov = rs - dist
        if not ov > 0.0:
            continue
        n_touch += 1
        so += ov
        e += ov * ov
        w = ov / dist
        for k in range(d):
            f = dx[k] * w
            F[j, k] += f
            F[i, k] += -f
    mov = so / n_touch if n_touch else 0.0
    return 0.5 * e, mov


# C901, PLR0913, PLR0915: numba kernel: one flat loop, arrays passed one by one
def _run_nb(x, v, F, W, fs, ist, a, b, off, rsum, xb, lim2, prm, it_stop):  # noqa: C901, PLR0913, PLR0915
    n, d = x.shape
    dt, alpha, E, mov = fs[0], fs[1], fs[2], fs[3]
    n_pos, it = ist[0], ist[1]
    dt_max, a0, f_a, ftol, etol, rtol = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5]
    max_iter = int(prm[6])
    step = np.empty((n, d))
    code = DONE
    while True:
        if it > 0:
            fmax = 0.0
            for i in range(n):
                for k in range(d):
                    fmax = max(fmax, abs(F[i, k]))
            if fmax < ftol or E / n < etol:
                code = DONE
                break
            if it % 10 == 0:
                s = 0.0
                for i in range(n):
                    for k in range(d):
                        s += F[i, k] * F[i, k]
                if math.sqrt(s / n) < rtol * mov:
                    code = DONE
                    break
        if it >= max_iter:
            code = LIMIT
            break
        if it >= it_stop:
            code = REPORT
            break
        it += 1
        P = 0.0
        for i in range(n):
            for k in range(d):
                P += F[i, k] * v[i, k]
        n_pos, dt, alpha, restart = _fire_adapt(P, n_pos, dt, alpha, dt_max, DT_MIN, a0, f_a)
        if restart:
            h = 0.5 * dt
            for i in range(n):
                for k in range(d):
                    x[i, k] -= h * v[i, k]
                    v[i, k] = 0.0
        sv = 0.0
        sf = 0.0
        for i in range(n):
            for k in range(d):
                v[i, k] += dt * F[i, k]
        for i in range(n):
            for k in range(d):
                sv += v[i, k] * v[i, k]
        for i in range(n):
            for k in range(d):
                sf += F[i, k] * F[i, k]
        vn = math.sqrt(sv)
        fn = math.sqrt(sf)
        if fn > 0.0:
            c1 = 1.0 - alpha
            c2 = alpha * vn / fn
            for i in range(n):
                for k in range(d):
                    v[i, k] = v[i, k] * c1
                    v[i, k] += c2 * F[i, k]
        big = 0.0
        for i in range(n):
            for k in range(d):
                step[i, k] = dt * v[i, k]
                big = max(big, abs(step[i, k]))
        if big > MAX_MOVE:
            c = MAX_MOVE / big
            for i in range(n):
                for k in range(d):
                    step[i, k] = step[i, k] * c
        moved = 0.0
        for i in range(n):
            s = 0.0
            for k in range(d):
                x[i, k] += step[i, k]
                u = x[i, k] - xb[i, k]
                if k == 0:
                    s = u * u
                else:
                    s = s + u * u
            moved = max(moved, s)
        if moved > lim2:
            code = REBUILD
            break
        E, mov = _forces_nb(x, a, b, off, rsum, F, W)
    fs[0], fs[1], fs[2], fs[3] = dt, alpha, E, mov
    ist[0], ist[1] = n_pos, it
    return code


# C901, PLR0913: numba kernel: one flat loop, arrays passed one by one (nopython takes no objects)
def _cell_pairs_nb(y, wrap, r, box, nc, head, nxt, skin, A, B, S):  # noqa: C901, PLR0913
    """Pairs ``i < j`` within ``r_i + r_j + skin`` by a periodic cell list.

    At least 3 cells a side; pairs sorted by ``(i, j)``. Returns their count (more than
    ``A.size``: the capacity was too small).
    """
    n, d = y.shape
    cap = A.shape[0]
    m = 0
    cid = np.empty(d, dtype=np.int64)
    sc = np.empty(d, dtype=np.int64)
    for i in range(n):
        for k in range(d):
            cid[k] = min(int(y[i, k] / box[k] * nc[k]), nc[k] - 1)
        m0 = m
        for nb in range(3**d):
            t = nb
            flat = 0
            for k in range(d):
                c = cid[k] + (t % 3) - 1
                t //= 3
                sc[k] = 0
                if c < 0:
                    c += nc[k]
                    sc[k] = -1
                elif c >= nc[k]:
                    c -= nc[k]
                    sc[k] = 1
                flat = flat * nc[k] + c
            j = head[flat]
            while j >= 0:
                if j > i:
                    s = 0.0
                    for k in range(d):
                        u = (y[j, k] + sc[k] * box[k]) - y[i, k]
                        s += u * u
                    lim = r[i] + r[j] + skin
                    if s < lim * lim:
                        if m < cap:
                            A[m] = i
                            B[m] = j
                            for k in range(d):
                                S[m, k] = sc[k] + wrap[i, k] - wrap[j, k]
                            # insertion sort of this particle's partners by j
                            q = m
                            while q > m0 and B[q - 1] > B[q]:
                                B[q - 1], B[q] = B[q], B[q - 1]
                                for k in range(d):
                                    S[q - 1, k], S[q, k] = S[q, k], S[q - 1, k]
                                q -= 1
                        m += 1
                j = nxt[j]
    return m


def cell_pairs(x, box, r, skin, capacity=0):
    """Pairs ``(a, b, shift)`` of unwrapped ``x`` within ``r_a + r_b + skin``.

    The shift of ``b`` is in box lengths; pairs are sorted by ``(a, b)``. None when the box
    has fewer than 3 cells a side or numba is missing.
    """
    if not HAVE_NUMBA:
        return None
    n, d = x.shape
    cutoff = 2.0 * float(r.max()) + skin
    nc = np.floor(box / cutoff).astype(np.int64)
    if np.any(nc < 3):
        return None
    wrap = np.floor(x / box)
    y = x - wrap * box
    wrap = wrap.astype(np.int64)
    c = np.minimum((y / box * nc).astype(np.int64), nc - 1)
    flat = np.zeros(n, dtype=np.int64)
    for k in range(d):
        flat = flat * nc[k] + c[:, k]
    head = np.full(int(np.prod(nc)), -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    _link_nb(flat, head, nxt)
    cap = max(int(capacity), 8 * n)
    while True:
        A = np.empty(cap, np.int64)
        B = np.empty(cap, np.int64)
        S = np.empty((cap, d), np.int64)
        m = _cell_pairs_nb(y, wrap, r, box, nc, head, nxt, skin, A, B, S)
        if m <= cap:
            return A[:m], B[:m], S[:m]
        cap = m


def _link_nb(flat, head, nxt):
    for i in range(flat.shape[0] - 1, -1, -1):
        nxt[i] = head[flat[i]]
        head[flat[i]] = i


# ------------------------------------------------------------------------ Hertz barostat
def _hertz_forces(u, lam, a, b, off0, rsum, kq, G):
    """Hertz forces on the scaled centres ``u`` (cell ``lam * box0``), into ``G`` (N, d).

    A pair ``q`` of overlap ``delta`` pushes with ``F = kq[q] delta^(3/2)``, ``kq`` the
    prefactor of :func:`granmod.laws.hertz_normal_force` at unit overlap; its energy is
    ``(2/5) F delta``. ``G`` is ``-dU/du = lam * (force on the centre)``. Returns the energy,
    the virial ``sum F |l|`` and the mean contact force.
    """
    d = u.shape[1]
    p = a.shape[0]
    G[:] = 0.0
    dx = np.empty(d)
    e = 0.0
    vir = 0.0
    sf = 0.0
    n_touch = 0
    for q in range(p):
        i, j = a[q], b[q]
        s = 0.0
        for k in range(d):
            dx[k] = lam * ((u[j, k] - u[i, k]) + off0[q, k])
            s += dx[k] * dx[k]
        rs = rsum[q]
        if not s < rs * rs:
            continue
        dist = math.sqrt(s)
        ov = rs - dist
        if not ov > 0.0:
            continue
        f = kq[q] * ov * math.sqrt(ov)
        n_touch += 1
        e += 0.4 * f * ov
        vir += f * dist
        sf += f
        w = lam * f / dist
        for k in range(d):
            g = dx[k] * w
            G[j, k] += g
            G[i, k] -= g
    return e, vir, (sf / n_touch if n_touch else 0.0)


# C901, PLR0913: numba kernel: one flat loop, arrays passed one by one
def _hertz_run(u, v, G, fs, ist, a, b, off0, rsum, kq, ub, prm, it_stop):  # noqa: C901, PLR0913
    """FIRE 2.0 on the enthalpy ``U + p V`` of the scaled centres ``u`` and the cell's scale.

    The scale's coordinate is ``t = c log(lam)``, its generalised force
    ``(sum F |l| - d p V) / c`` and its velocity ``fs[5]``; ``fs`` holds
    ``(dt, alpha, t, G_t, mean contact force, v_t, lam at the list's build)``; ``prm`` holds
    ``(dt_max, dt_min, a0, f_a, ftol, p, V0, c, max_move, skin, box0 norm, max_iter)``.
    Stops (DONE) when every generalised force is below ``ftol``, to have the pair list
    rebuilt (REBUILD: a centre moved by half the skin, the cell's change counted), at
    ``it_stop`` (REPORT) or ``max_iter`` (LIMIT).
    """
    n, d = u.shape
    dt, alpha, t, gt, fmean, vt, lam_b = fs[0], fs[1], fs[2], fs[3], fs[4], fs[5], fs[6]
    n_pos, it = ist[0], ist[1]
    dt_max, dt_min, a0, f_a, ftol, pr, V0, c = (
        prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6], prm[7]
    )  # fmt: skip
    max_move, skin, bnorm, max_iter = prm[8], prm[9], prm[10], int(prm[11])
    code = DONE
    while True:
        fmax = abs(gt)
        for i in range(n):
            for k in range(d):
                fmax = max(fmax, abs(G[i, k]))
        if fmax < ftol:
            code = DONE
            break
        if it >= max_iter:
            code = LIMIT
            break
        if it >= it_stop:
            code = REPORT
            break
        it += 1
        P = vt * gt
        for i in range(n):
            for k in range(d):
                P += G[i, k] * v[i, k]
        n_pos, dt, alpha, restart = _fire_adapt(P, n_pos, dt, alpha, dt_max, dt_min, a0, f_a)
        if restart:
            h = 0.5 * dt
            for i in range(n):
                for k in range(d):
                    u[i, k] -= h * v[i, k]
                    v[i, k] = 0.0
            t -= h * vt
            vt = 0.0
        for i in range(n):
            for k in range(d):
                v[i, k] += dt * G[i, k]
        vt += dt * gt
        sv = vt * vt
        sg = gt * gt
        for i in range(n):
            for k in range(d):
                sv += v[i, k] * v[i, k]
                sg += G[i, k] * G[i, k]
        vn = math.sqrt(sv)
        gn = math.sqrt(sg)
        if gn > 0.0:
            c1 = 1.0 - alpha
            c2 = alpha * vn / gn
            for i in range(n):
                for k in range(d):
                    v[i, k] = v[i, k] * c1 + c2 * G[i, k]
            vt = vt * c1 + c2 * gt
        big = abs(dt * vt)
        for i in range(n):
            for k in range(d):
                big = max(big, abs(dt * v[i, k]))
        h = dt * (max_move / big if big > max_move else 1.0)
        t += h * vt
        lam = math.exp(t / c)
        moved = 0.0
        for i in range(n):
            s = 0.0
            for k in range(d):
                u[i, k] += h * v[i, k]
                w = lam * u[i, k] - lam_b * ub[i, k]
                s += w * w
            moved = max(moved, s)
        if math.sqrt(moved) + 0.5 * abs(lam - lam_b) * bnorm > 0.5 * skin:
            code = REBUILD
            break
        _, vir, fmean = _hertz_forces(u, lam, a, b, off0, rsum, kq, G)
        gt = (vir - d * pr * V0 * lam**d) / c
    fs[0], fs[1], fs[2], fs[3], fs[4], fs[5] = dt, alpha, t, gt, fmean, vt
    ist[0], ist[1] = n_pos, it
    return code


if HAVE_NUMBA:
    _fire_adapt = numba.njit(cache=True, nogil=True)(_fire_adapt)  # before the kernels
    _forces_nb = numba.njit(cache=True, nogil=True)(_forces_nb)
    _run_nb = numba.njit(cache=True, nogil=True)(_run_nb)
    _cell_pairs_nb = numba.njit(cache=True, nogil=True)(_cell_pairs_nb)
    _link_nb = numba.njit(cache=True, nogil=True)(_link_nb)
    forces: Callable[..., Any] = _forces_nb
    fire_run: Callable[..., Any] = _run_nb
    hertz_forces: Callable[..., Any] = numba.njit(cache=True, nogil=True)(_hertz_forces)
    _hertz_forces = hertz_forces  # the run kernel calls the compiled forces
    hertz_run: Callable[..., Any] = numba.njit(cache=True, nogil=True)(_hertz_run)
else:  # pragma: no cover
    forces, fire_run = _forces_np, _run_np
    hertz_forces, hertz_run = _hertz_forces, _hertz_run
