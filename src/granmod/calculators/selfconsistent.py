r"""The self-consistent estimate of Misra & Chang (eqns 38-56).

Every cell ``n`` (stiffness ``C^n``, eqn 28) is an ellipsoidal inhomogeneity in the
effective medium ``C``; its strain is ``eps^n = H^n eps`` (eqn 38) and ``C = <C^n H^n>``
(eqn 41, ``<.>`` the volume average ``(1/V) sum_n V^n .``), with ``C`` on both sides.

Formulation through the Hill polarisation
-----------------------------------------
With the Hill polarisation ``P`` of the cell shape in ``C``
(:func:`granmod.eshelby.hill_polarization`) the Eshelby tensor is ``E = P C`` (eqn 51:
``Delta eps^n = P C eps*``). Eqn 52 says
``C^n eps^n = C (eps^n - eps*)``, i.e. ``C eps* = (C - C^n) eps^n``, so
``eps^n - eps = Delta eps^n = P (C - C^n) eps^n`` and

.. math::

    H^n = [I + P (C^n - C)]^{-1}
        = (C^n + C_*)^{-1} (C + C_*), \qquad C_* = P^{-1} - C,

with ``I`` the **full** identity on the non-symmetric strain space (``delta_ik delta_jl``,
4 or 9 components; the symmetrised ``I`` of eqn 40 would kill the rotational part). The
second form uses ``I + P X = P (P^{-1} + X)``. This equals eqn 54
(``I + (C - C^n - C E^{-1})^{-1} (C^n - C)``, where ``C E^{-1} = P^{-1}``) and eqn 56
(``[E (C^{-1} C^n - I) + I]^{-1}``, where ``E C^{-1} = P``) wherever ``C`` and ``E`` are
invertible (tested), but needs neither ``C^{-1}`` nor ``E^{-1}``: ``P`` is symmetric
positive definite on the full space whenever every acoustic tensor is, also when ``C`` is
singular on antisymmetric strains (``Ks = 0``), and ``C_*`` (Hill's constraint tensor) is
positive semi-definite, so ``C^n + C_*`` is safely invertible for every cell, void cells
(``C^n = 0``) included. The fixed-point map is

.. math::

    g(C) = \langle C^n H^n \rangle = P^{-1} - C_* Q P^{-1}, \qquad
    Q = \langle (C^n + C_*)^{-1} \rangle,

one batched inverse of the ``d² x d²`` matrices per evaluation, and ``<H^n> = Q P^{-1}``,
so that at the fixed point ``Q = P`` and ``<H^n> = I`` (eqn 39).

Iteration
---------
From the uniform-strain start ``<C^n>`` (eqn 34 with the cell tensors used), the iterate is
kept major-symmetric and the map is accelerated by Anderson mixing (type II, depth
``memory``) with a restart safeguard, or iterated plainly (``acceleration="none"``). The
residual is ``|g(C) - C|_F / |C|_F`` of the returned ``C``; it must fall below ``tol``
within ``max_iter`` evaluations of ``g``, or :class:`~granmod.errors.ConvergenceError` is
raised.

``Ks = 0``: every cell tensor vanishes on antisymmetric strains; the solver then works on
the symmetric strain space (cell tensors and iterate projected with
:func:`granmod.tensors.symmetric_projector`; ``H^n`` is the identity on antisymmetric
strains). As ``Ks/Kn -> 0`` the result tends to that one continuously (``P``, ``C_*`` and
``H^n`` are smooth in ``C``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..cells import PINV_RTOL, bl_inverse, cell_tensors
from ..errors import ConvergenceError, GranmodError, ParameterError, SolverError
from ..laws import LinearContactLaw
from ..packing import Packing
from ..results import CalculationOutput
from ..tensors import symmetric_projector
from .base import Calculator
from .estimates import cell_diagnostics, estimate_fields
from .options import CELL_OPTIONS, SELF_CONSISTENT_OPTIONS, Option

#: Default options of the self-consistent scheme (docs/theory.md §7.2): the one home of these
#: values, read by :func:`self_consistent`, by the ``sc`` calculator and by the ``cluster``
#: calculator's self-consistent average. ``semi_axes=None`` is the circle/sphere of the paper;
#: ``n_quad=None`` the adaptive quadrature of the Hill polarisation.
SC_DEFAULTS: Mapping[str, Any] = MappingProxyType(
    {
        "semi_axes": None,
        "tol": 1e-10,
        "max_iter": 200,
        "acceleration": "anderson",
        "n_quad": None,
    }
)

#: Relative size of the antisymmetric response below which cell tensors count as frictionless.
SYMMETRIC_RTOL = 1e-12
#: An iterate whose smallest stiffness on symmetric strains falls below this fraction of the
#: start's largest has collapsed (no positive definite self-consistent solution).
COLLAPSE_RTOL = 1e-10
#: Evaluations without a new best residual after which the iteration counts as stagnated.
STAGNATION = 50


@dataclass
class SelfConsistentResult:
    """Outcome of :func:`self_consistent`.

    Attributes
    ----------
    stiffness : (d², d²) array
        The self-consistent effective tensor ``C`` (eqn 56), major-symmetric.
    polarization : (d², d²) array
        Hill polarisation ``P`` of the cell shape in ``C``.
    iterations : int
        Evaluations of the fixed-point map after the start.
    residual : float
        ``|g(C) - C|_F / |C|_F`` at the returned ``C``.
    mean_concentration_error : float
        ``|<H^n> - I|_F`` at the returned ``C`` (eqn 39).
    symmetric_space : bool
        Whether the solve ran on the symmetric strain space (frictionless cells).
    history : list of float
        Residual of every iterate.
    """

    stiffness: NDArray[np.float64]
    polarization: NDArray[np.float64]
    iterations: int
    residual: float
    mean_concentration_error: float
    symmetric_space: bool
    acceleration: str
    history: list[float] = field(default_factory=list)
    _cells: NDArray[np.float64] | None = field(default=None, repr=False)

    @property
    def constraint(self) -> NDArray[np.float64]:
        """Hill's constraint tensor ``C_* = P^-1 - C``."""
        return np.linalg.inv(self.polarization) - self.stiffness

    def concentration(self, cell_stiffness: ArrayLike | None = None) -> NDArray[np.float64]:
        """Concentration tensors ``H^n = (C^n + C_*)^-1 (C + C_*)`` (eqn 54), (N, d², d²)."""
        Cn = self._cells if cell_stiffness is None else _bl(np.asarray(cell_stiffness, float))
        if Cn is None:  # pragma: no cover
            raise GranmodError("no cell tensors stored: pass cell_stiffness")
        Pinv = np.linalg.inv(self.polarization)
        Cstar = Pinv - self.stiffness
        k, n = Cn.shape[0], Cn.shape[-1]
        H = np.empty((n, k, k))
        for s in range(0, n, BLOCK):
            e = min(s + BLOCK, n)
            Minv = bl_inverse(Cn[..., s:e] + Cstar[:, :, None], overwrite=True)
            H[s:e] = np.einsum("abn,bc->nac", Minv, Pinv)
        return H


#: Cells per block in the batched inversions (the block's matrices stay in cache).
BLOCK = 4096


def mean_inverse(
    Cn_bl: NDArray[np.float64], Cstar: NDArray[np.float64], w: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``Q = sum_n w_n (C^n + C_*)^-1`` for batch-last cell tensors ``(k, k, N)``.

    Block by block, so that each block's matrices are inverted in cache (one pass over the
    cell tensors per call).
    """
    k, n = Cn_bl.shape[0], Cn_bl.shape[-1]
    Q = np.zeros((k, k))
    buf = np.empty((k, k, min(BLOCK, n)))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for s in range(0, n, BLOCK):
            e = min(s + BLOCK, n)
            M = buf[..., : e - s]
            np.add(Cn_bl[..., s:e], Cstar[:, :, None], out=M)
            Q += bl_inverse(M, overwrite=True) @ w[s:e]
    return Q


def _bl(C: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.ascontiguousarray(np.moveaxis(C, 0, -1))


def _default_polarization(
    semi_axes: ArrayLike | None, n_quad: int | None
) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    from ..eshelby import hill_polarization

    def pol(C: NDArray[np.float64]) -> NDArray[np.float64]:
        return hill_polarization(C, semi_axes, n_quad=n_quad)

    return pol


class _Map:
    """The fixed-point map ``g`` on major-symmetric tensors (upper-triangle parameters)."""

    def __init__(self, Cn_bl, w, pol, S):
        self.Cn = Cn_bl
        self.w = w
        self.pol = pol
        self.S = S
        k = Cn_bl.shape[0]
        self.iu = np.triu_indices(k)
        self.k = k

    def matrix(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        C = np.zeros((self.k, self.k))
        C[self.iu] = x
        C = C + np.triu(C, 1).T
        return C if self.S is None else self.S @ C @ self.S

    def vector(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        return (0.5 * (C + C.T))[self.iu]

    def __call__(self, C: NDArray[np.float64]):
        """``g(C)``, ``P`` and ``<H> - I`` for a symmetric ``C``."""
        P = self.pol(C)
        Pinv = np.linalg.inv(P)
        Pinv = 0.5 * (Pinv + Pinv.T)
        Cstar = Pinv - C
        if self.S is not None:
            Cstar = 0.5 * (Cstar + Cstar.T)
        Q = mean_inverse(self.Cn, Cstar, self.w)
        if not np.all(np.isfinite(Q)):
            raise SolverError("self-consistent: C^n + C_* is not invertible for some cell")
        Q = 0.5 * (Q + Q.T)
        g = Pinv - Cstar @ Q @ Pinv
        Hmean = Q @ Pinv
        return g, P, Hmean - np.eye(self.k)


# PLR0913: the solver's options as keywords
def self_consistent(  # noqa: PLR0913
    cell_stiffness: ArrayLike,
    cell_volumes: ArrayLike,
    *,
    semi_axes: ArrayLike | None = SC_DEFAULTS["semi_axes"],
    tol: float = SC_DEFAULTS["tol"],
    max_iter: int = SC_DEFAULTS["max_iter"],
    acceleration: str = SC_DEFAULTS["acceleration"],
    memory: int = 5,
    initial: ArrayLike | None = None,
    symmetric_space: bool | None = None,
    polarization: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
    n_quad: int | None = SC_DEFAULTS["n_quad"],
) -> SelfConsistentResult:
    """Solve eqn 56 for given cell tensors and volumes (module docstring).

    Parameters
    ----------
    cell_stiffness : (N, d², d²) array_like
        Major-symmetric, positive semi-definite cell tensors on the non-symmetric strain
        space (eqn 28, or any synthetic set: a two-phase composite, ...).
    cell_volumes : (N,) array_like
        Positive weights ``V^n`` (only ratios matter).
    semi_axes : array_like, optional
        Semi-axes of the cell shape along the coordinate axes; circle/sphere by default.
    tol : float
        Relative residual to reach (default ``1e-10``).
    max_iter : int
        Largest number of map evaluations.
    acceleration : {"anderson", "none"}
        Anderson mixing or plain fixed-point iteration.
    memory : int
        Depth of the Anderson history.
    initial : (d², d²) array_like, optional
        Starting tensor; default the uniform-strain average ``<C^n>``.
    symmetric_space : bool, optional
        Work on symmetric strains (``Ks = 0``); default: detected from the cell tensors
        (antisymmetric response below ``1e-12`` of the largest entry).
    polarization : callable, optional
        ``C -> P``; default :func:`granmod.eshelby.hill_polarization` with ``semi_axes`` and
        ``n_quad``.
    n_quad : int, optional
        Fixed quadrature order of the default polarisation (adaptive when omitted).

    Returns
    -------
    SelfConsistentResult

    Raises
    ------
    ConvergenceError
        The residual did not fall below ``tol`` in ``max_iter`` evaluations.

    Examples
    --------
    >>> from granmod.tensors import isotropic_stiffness, full_to_voigt_stiffness, isotropic_moduli
    >>> C0 = isotropic_stiffness(2, 2.0, 1.0)
    >>> r = self_consistent([C0, 0 * C0], [0.9, 0.1])    # 10 % circular holes
    >>> E = isotropic_moduli(full_to_voigt_stiffness(r.stiffness)).youngs
    >>> round(E / isotropic_moduli(full_to_voigt_stiffness(C0)).youngs, 9)   # 1 - 3 phi
    0.7
    """
    Cn, w = _checked_cells(cell_stiffness, cell_volumes)
    _check_iteration(acceleration, tol, max_iter, memory)
    d = math.isqrt(Cn.shape[1])
    Cn_bl, scale, symmetric_space = _batch_last(Cn, symmetric_space)
    S = symmetric_projector(d)
    pol = polarization or _default_polarization(semi_axes, n_quad)
    g = _Map(Cn_bl, w, pol, S if symmetric_space else None)
    C0 = Cn_bl @ w if initial is None else np.asarray(initial, float)
    C0 = 0.5 * (C0 + C0.T)
    run = _FixedPoint(g, C0, S, scale, acceleration)
    C, P, dH, res, it = run.solve(g.vector(C0), tol, int(max_iter), int(memory))
    return SelfConsistentResult(
        stiffness=C,
        polarization=P,
        iterations=it,
        residual=res,
        mean_concentration_error=float(np.linalg.norm(dH)),
        symmetric_space=bool(symmetric_space),
        acceleration=acceleration,
        history=run.history,
        _cells=Cn_bl,
    )


def _checked_cells(
    cell_stiffness: ArrayLike, cell_volumes: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The (N, k, k) cell tensors and the volume fractions, each bad input named."""
    Cn = np.asarray(cell_stiffness, dtype=float)
    if Cn.ndim != 3 or Cn.shape[1] != Cn.shape[2] or Cn.shape[1] not in (4, 9):
        raise ParameterError(f"cell_stiffness must be (N, 4, 4) or (N, 9, 9), got {Cn.shape}")
    n = Cn.shape[0]
    v = np.asarray(cell_volumes, dtype=float)
    if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ParameterError(f"cell_volumes must be {n} positive numbers, got shape {v.shape}")
    if not np.all(np.isfinite(Cn)):
        raise ParameterError("cell_stiffness has non-finite entries")
    return Cn, v / v.sum()


def _check_iteration(acceleration: str, tol: float, max_iter: int, memory: int) -> None:
    """ParameterError naming the first unusable iteration option."""
    if acceleration not in ("anderson", "none"):
        raise ParameterError(f"acceleration must be 'anderson' or 'none', got {acceleration!r}")
    if not (0 < tol < 1):
        raise ParameterError(f"tol must be in (0, 1), got {tol}")
    if int(max_iter) < 1 or int(memory) < 1:
        raise ParameterError(f"max_iter and memory must be >= 1, got {max_iter}, {memory}")


def _batch_last(
    Cn: NDArray[np.float64], symmetric_space: bool | None
) -> tuple[NDArray[np.float64], float, bool]:
    """(k, k, N) cell tensors, their largest entry, and whether they act on symmetric strains.

    On the symmetric space (``Ks = 0``, or asked for) the tensors are projected,
    ``C <- S C S`` with ``S = I - W W^T`` and ``W`` an orthonormal antisymmetric basis.
    Every later pass runs on the long contiguous batch-last vectors.
    """
    k = Cn.shape[1]
    d = math.isqrt(k)
    Cn_bl = _bl(Cn)
    scale = float(np.abs(Cn_bl).max())
    if scale == 0:
        raise ParameterError("every cell tensor is zero: no effective medium")
    asym = float(np.abs(Cn_bl - np.swapaxes(Cn_bl, 0, 1)).max())
    if asym > 1e-10 * scale:
        raise ParameterError(f"cell_stiffness must be major-symmetric: max|C - C.T| = {asym:.3g}")
    W = np.linalg.eigh(symmetric_projector(d))[1][:, : k - (d * (d + 1)) // 2]
    CW = np.einsum("abn,bw->awn", Cn_bl, W, optimize=True)
    if symmetric_space is None:
        symmetric_space = float(np.abs(CW).max()) <= SYMMETRIC_RTOL * scale
    if symmetric_space:
        WCW = np.einsum("av,awn->vwn", W, CW, optimize=True)
        Cn_bl -= np.einsum("awn,bw->abn", CW, W, optimize=True)
        Cn_bl -= np.einsum("aw,bwn->abn", W, CW, optimize=True)
        Cn_bl += np.einsum("av,vwn,bw->abn", W, WCW, W, optimize=True)
    return Cn_bl, scale, bool(symmetric_space)


_RECOVERABLE = (ParameterError, SolverError, ConvergenceError, np.linalg.LinAlgError)


class _Anderson:
    """Anderson mixing over the last ``memory + 1`` pairs ``(x, g(x))``; plain steps if none."""

    def __init__(self, memory: int, active: bool) -> None:
        self.memory, self.active = memory, active
        self.X: list[NDArray[np.float64]] = []
        self.G: list[NDArray[np.float64]] = []

    def step(self, x: NDArray[np.float64], gx: NDArray[np.float64]) -> tuple[Any, bool]:
        """The next iterate, and whether it is an extrapolation (not the plain ``g(x)``)."""
        if not self.active:
            return gx, False
        self.X.append(x)
        self.G.append(gx)
        if len(self.X) > self.memory + 1:
            self.X.pop(0)
            self.G.pop(0)
        if len(self.X) == 1:
            return gx, False
        F = np.array(self.G) - np.array(self.X)  # residuals, (m+1, p)
        dF = np.diff(F, axis=0).T
        dG = np.diff(np.array(self.G), axis=0).T
        gamma = np.linalg.lstsq(dF, F[-1], rcond=None)[0]
        return gx - dG @ gamma, True

    def clear(self) -> None:
        """Forget the history (after a failed or diverging extrapolation)."""
        self.X.clear()
        self.G.clear()


class _FixedPoint:
    """The iteration ``C <- g(C)`` with its safeguards: stiffness kept, restarts, stagnation."""

    def __init__(self, g: _Map, C0: NDArray[np.float64], S: NDArray[np.float64],
                 scale: float, acceleration: str) -> None:  # fmt: skip
        d = math.isqrt(S.shape[0])
        self.g, self.scale, self.acceleration = g, scale, acceleration
        # orthonormal basis of the symmetric strains: the physical stiffness lives there
        self.Vs = np.linalg.eigh(S)[1][:, -(d * (d + 1)) // 2 :]
        self.lam0 = float(np.linalg.eigvalsh(self.Vs.T @ C0 @ self.Vs).max())
        self.history: list[float] = []
        self.C = C0

    def evaluate(self, x: NDArray[np.float64]) -> tuple[Any, ...]:
        """``C``, ``g(C)``, ``P``, ``<H> - I`` and the relative residual at the iterate ``x``."""
        C = self.C = self.g.matrix(x)
        lam = float(np.linalg.eigvalsh(self.Vs.T @ C @ self.Vs).min())
        if not lam > COLLAPSE_RTOL * self.lam0:
            raise ConvergenceError(
                f"the iterate has lost its stiffness on symmetric strains (smallest "
                f"eigenvalue {lam:.3g}, start {self.lam0:.3g}): no positive definite solution"
            )
        gC, P, dH = self.g(C)
        res = float(np.linalg.norm(gC - C) / np.linalg.norm(C))
        return C, gC, P, dH, res

    def failed(self, exc: Exception, it: int) -> ConvergenceError:
        """The error of an iterate that left the admissible set."""
        return ConvergenceError(
            f"self-consistent iteration ({self.acceleration}) failed at iteration {it}: the "
            f"effective medium has become (nearly) singular, e.g. an under-coordinated "
            f"network losing its stiffness (largest |C| {np.abs(self.C).max():.3g}, cell "
            f"tensors up to {self.scale:.3g}): {exc}"
        )

    def solve(
        self, x: NDArray[np.float64], tol: float, max_iter: int, memory: int
    ) -> tuple[Any, ...]:
        """Iterate from ``x`` to ``tol``: ``C``, ``P``, ``<H> - I``, the residual and the count."""
        try:
            C, gC, P, dH, res = self.evaluate(x)
        except _RECOVERABLE as exc:
            raise self.failed(exc, 0) from exc
        self.history.append(res)
        best, it_best, it = (res, x, gC), 0, 0
        mixer = _Anderson(memory, self.acceleration == "anderson")
        while res >= tol:
            if it >= max_iter:
                raise ConvergenceError(
                    f"self-consistent iteration ({self.acceleration}) did not reach "
                    f"tol={tol:g} in {max_iter} evaluations: residual {res:.3g} (best "
                    f"{best[0]:.3g})"
                )
            x_new, extrapolated = mixer.step(x, self.g.vector(gC))
            it += 1
            try:
                C, gC, P, dH, res = self.evaluate(x_new)
            except _RECOVERABLE as exc:
                if not extrapolated:
                    raise self.failed(exc, it) from exc
                # the extrapolation left the admissible set: restart from the best iterate
                mixer.clear()
                x_new = self.g.vector(best[2])
                try:
                    C, gC, P, dH, res = self.evaluate(x_new)
                except _RECOVERABLE as exc2:
                    raise self.failed(exc2, it) from exc2
            self.history.append(res)
            if res > 10.0 * best[0]:
                mixer.clear()
            x = x_new
            if res < best[0]:
                best, it_best = (res, x, gC), it
            elif it - it_best > STAGNATION:
                raise ConvergenceError(
                    f"self-consistent iteration ({self.acceleration}) stagnated: no progress "
                    f"in {STAGNATION} evaluations, residual {res:.3g} (best {best[0]:.3g}); "
                    "the effective stiffness may be tending to zero (no positive solution)"
                )
        return C, P, dH, res, it


def self_consistent_with(
    cell_stiffness: NDArray[np.float64],
    cell_volumes: NDArray[np.float64],
    parameters: dict[str, Any],
    law: LinearContactLaw,
    initial: NDArray[np.float64] | None = None,
) -> SelfConsistentResult:
    """Run :func:`self_consistent` with a calculator's parameters.

    The parameters are ``semi_axes``, ``tol``, ``max_iter``, ``acceleration`` and ``n_quad``;
    the symmetric strain space is used where ``law`` is frictionless (Ks = 0). The one place
    the calculators map their options to the solver. ``initial`` is the starting tensor
    (default: the uniform-strain average).
    """
    return self_consistent(
        cell_stiffness,
        cell_volumes,
        semi_axes=parameters["semi_axes"],
        tol=parameters["tol"],
        max_iter=parameters["max_iter"],
        acceleration=parameters["acceleration"],
        symmetric_space=True if law.frictionless else None,
        n_quad=parameters["n_quad"],
        initial=initial,
    )


class SelfConsistentCalculator(Calculator):
    """Self-consistent estimate (eqn 56) with its cell fields.

    Parameters
    ----------
    law : LinearContactLaw
    semi_axes : sequence of float, optional
        Cell shape (semi-axes along x, y[, z]); circle/sphere by default (the paper).
    tol : float
        Relative residual of the fixed point (default ``1e-10``).
    max_iter : int
        Largest number of iterations (a :class:`~granmod.errors.ConvergenceError` beyond).
    acceleration : {"anderson", "none"}
    relax_rotation : bool
        Cell tensors that also relax the particle rotation (see ``local``).
    cell_volume : {"paper", "laguerre"}
    pinv_rtol : float
        Eigenvalue cut of the pseudo-inverse in the cell tensors.
    n_quad : int, optional
        Fixed quadrature order of the Hill polarisation (adaptive by default).
    prestress : bool
        Add the geometric stiffness of the law's recorded contact forces to the cells
        (:func:`granmod.cells.cell_tensors` with ``contact_forces``; docs/theory.md §4.6);
        not with ``relax_rotation``. Off by default.

    Fields: ``concentration`` ``H^n`` (eqn 54), ``cell_stiffness`` (eqn 28), and per load
    case ``cell_strain`` (eqn 38), ``cell_stress`` (eqn 26), contact relative displacements
    (eqn 23 from both cells, their mean oriented ``a -> b``), forces and their parts.
    Diagnostics: ``iterations``, ``residual``, ``mean_concentration_error``
    (``|<H> - I|_F``), ``tolerance``, ``acceleration``, ``symmetric_space``, ``warm_start``
    (1 when the iteration started from :attr:`initial`).

    Attributes
    ----------
    initial : (d², d²) ndarray or None
        Starting tensor of the next iteration (e.g. the solution at a neighbouring Ks/Kn,
        :func:`granmod.study.jobs.run_batch`); the fixed point, to ``tol``, does not depend
        on it, only the number of iterations does. Default: the uniform-strain average.
    """

    initial: NDArray[np.float64] | None = None

    name: ClassVar[str] = "sc"
    default_parameters: ClassVar[dict[str, Any]] = {
        **SC_DEFAULTS,
        "relax_rotation": False,
        "cell_volume": "paper",
        "pinv_rtol": PINV_RTOL,
        "prestress": False,
    }
    option_specs: ClassVar[dict[str, Option]] = (
        CELL_OPTIONS | SELF_CONSISTENT_OPTIONS | {"prestress": Option.boolean()}
    )

    def calculate(
        self, packing: Packing, strains: NDArray[np.float64] | None
    ) -> CalculationOutput:
        """Cell tensors, the self-consistent fixed point, then the fields of ``strains``."""
        prm = self.parameters
        cells = cell_tensors(
            packing,
            self.law,
            relax="rotation" if prm["relax_rotation"] else "translation",
            cell_volume=prm["cell_volume"],
            pinv_rtol=prm["pinv_rtol"],
            contact_forces=self.law.contact_forces(packing) if prm["prestress"] else None,
        )
        sc = self_consistent_with(cells.stiffness, cells.volumes, prm, self.law, self.initial)
        diag = {
            **cell_diagnostics(cells),
            "iterations": sc.iterations,
            "residual": sc.residual,
            "mean_concentration_error": sc.mean_concentration_error,
            "tolerance": float(prm["tol"]),
            "acceleration": prm["acceleration"],
            "symmetric_space": sc.symmetric_space,
            "warm_start": int(self.initial is not None),
        }
        fields: dict[str, NDArray[np.float64]] = {}
        if strains is not None:
            H = sc.concentration()
            n, d = packing.n_particles, packing.dim
            L = strains.shape[0]
            e = np.einsum("nab,Lb->Lna", H, strains.reshape(L, d * d), optimize=True)
            fields = estimate_fields(packing, cells, strains, e.reshape(L, n, d, d))
            fields["concentration"] = H
        return CalculationOutput(sc.stiffness, fields, diag)
