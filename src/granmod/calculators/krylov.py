"""The Krylov estimate: an energy upper bound whose accuracy the user chooses.

For an imposed mean strain, every kinematically admissible fluctuation field has at least the
energy of the equilibrium field (minimum potential energy; docs/theory.md, "Bounds"). The
Krylov estimate minimises the network's energy for all the Voigt unit strains together over a
preconditioned block Krylov space of the discrete method's reduced fluctuation problem
``K x = f`` (:func:`granmod.calculators.discrete.assemble_system`: the same pruning of
danglers, finite clusters, pins and rotational unknowns), by breakdown-free block conjugate
gradients (Ji & Li 2017: the search block is re-orthonormalised every iteration and its
directions that became dependent are dropped). Iterate ``k`` gives the trial field ``x_k``;
its stiffness is the Gram (energy) form

    ``C_k = (1/V) D_k^T K D_k``,    ``D_k = A - S x_k`` (relative displacements, eqn 1),

so that ``C_k - C`` is positive semi-definite whatever the arithmetic error of ``x_k``: an
upper bound of the discrete stiffness as a quadratic form. ``C_k`` decreases with ``k`` and
equals the discrete stiffness at convergence.

* Iteration 0 is the affine field of the whole network: exactly the ``uniform`` estimate
  (rattlers and finite clusters included, as uniform strain has them). From iteration 1 the
  exact reductions act: danglers and finite clusters are given the motion that makes their
  contacts force-free (their energy is then zero for any field of the core).
* Error estimate (after the a-posteriori estimates of the conjugate-gradient energy error
  from the decrease over a window of iterations, Strakos & Tichy 2002, here on the matrix
  ``C_k``): with ``Delta_k = |C_{k-w} - C_k|_F`` the decrease over the last ``w =``
  :data:`ERROR_WINDOW` iterations and ``rho`` the slowest contraction ``Delta_j /
  Delta_{j-w}`` of every window so far (``2 w <= j <= k``), the error is estimated by the
  geometric tail ``|C_k - C|_F <= sum_{i>=1} |C_{k+(i-1)w} - C_{k+iw}|_F ~ Delta_k rho / (1
  - rho)``, and at least ``Delta_k`` (the triangle inequality gives the first bound, every
  decrease being positive semi-definite; the second holds while the iteration keeps
  contracting at least as fast as over its slowest window). It is reported relative to
  ``|C_k|_F - estimate``, a lower bound of ``|C|_F``, of the Voigt matrix; the tail is
  multiplied by the safety factor :data:`ESTIMATE_SAFETY`, and the estimate is available
  from iteration ``2 w`` on (:class:`ErrorTail`). It extrapolates, so it is only as honest as
  the convergence is regular: a plateau that has not begun yet (a floppy network's soft
  modes, block Jacobi's long waves) can make it too small (measured: docs/benchmarks.md,
  "Krylov error estimate").

Options: ``rtol`` (stop when the estimated relative error is at most ``rtol``; default
1e-2), ``iterations`` (a fixed number of iterations instead; 0 gives ``uniform``),
``preconditioner`` (``"jacobi"``: the inverse of every particle's diagonal block;
``"two-level"``: block Jacobi plus an exact coarse solve on the rigid motions of aggregates
of particles; ``"amg"``: one V-cycle of pyamg's smoothed aggregation with the rigid-body
motions as near-null space; ``"none"``; ``"auto"``: what was measured fastest at an honest
error estimate, docs/benchmarks.md), ``max_iter``, ``precision`` (``"single"``: the
iterations' blocks and products in float32, the Gram form of the final iterate in double;
``"auto"``: single from rtol 1e-3 and 10^5 unknowns, :meth:`KrylovCalculator.precision_of`).
Products with the stiffness go through
the energy operator ``W`` (``K = W^T W``, :attr:`FluctuationSystem.energy_operator`); the
stiffness of the intermediate iterates (for the error estimate) follows from the energy
decrease of every step (``q x q``, :func:`granmod.iterative.block_conjugate_gradients`), the
reported one is the Gram form of the final iterate; the matrix is assembled only for
``"amg"``.
With :func:`granmod.progress.reporting` installed (the CLI's progress bar), every iteration
reports its number and estimated error.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .. import iterative, progress
from ..errors import ConvergenceError, ParameterError
from ..iterative import AGGREGATE_SIZE, MAX_AGGREGATES
from ..laws import contact_stiffness_tensors
from ..network import ContactNetwork
from ..packing import Packing
from ..prestress import (
    add_uniform_geometric_forces,
    geometric_energy,
    pair_hessian,
    uniform_geometric_energy,
)
from ..results import CalculationOutput
from ..tensors import voigt_to_full
from .base import Calculator, secant_start
from .discrete import (
    FamilyPreconditioner,
    FluctuationSystem,
    LawFamilySystem,
    _clean_stiffness,
    _prestress_energy,
    add_prestress,
    assemble_system,
    network_diagnostics,
    network_fields,
    prestress_fields,
    reconstruct,
    reduce_network,
    system_preconditioner,
    warn_mechanisms,
)
from .options import FRACTION, Option

if TYPE_CHECKING:
    import xarray as xr

    from ..laws import LinearContactLaw

#: Iterations ``w`` of the window whose decrease and contraction give the error estimate.
ERROR_WINDOW = 4
#: Largest contraction per window taken at face value (a stagnating iteration).
MAX_CONTRACTION = 0.999
#: Factor on the extrapolated tail: the extrapolation alone underestimated by up to 2.2x in
#: the replay of the stopping rule with the multigrid preconditioner (docs/benchmarks.md,
#: "Krylov error estimate"; ``python benchmarks/bench_krylov.py --honesty``).
ESTIMATE_SAFETY = 3.0
#: Preconditioners by name (``"auto"`` picks one per dimension: :attr:`KrylovCalculator.auto`).
PRECONDITIONERS = ("auto", *iterative.PRECONDITIONERS)
#: Floating-point types of the iterations (``"auto"``: :meth:`KrylovCalculator.precision_of`).
PRECISIONS = ("auto", "double", "single")


# ------------------------------------------------------------------- error estimate
class ErrorTail:
    """The estimated ``|C_k - C|_F`` of a sequence of iterates ``C_k``, fed one at a time.

    With ``Delta_j = |C_{j-w} - C_j|_F`` the decrease over a window of ``w = window``
    iterations and ``rho_j = Delta_j / Delta_{j-w}`` its contraction, the estimate at ``k``
    is :data:`ESTIMATE_SAFETY` times the tail ``Delta_k rho / (1 - rho)`` of a geometric
    sequence, and at least ``Delta_k``, with ``rho`` the slowest contraction so far: the
    largest of the last ``rho_k`` and of every earlier ``rho_j < 1`` (a window whose decrease
    grew, ``rho_j >= 1``, marks a speed-up, such as the end of a plateau, not a rate),
    at most :data:`MAX_CONTRACTION`. ``nan`` until ``2 w`` iterations, 0 where the last
    window did not change ``C``. The slowest window rather than the last: convergence that
    has sped up can slow down again (the soft modes of floppy networks: at Ks/Kn below 1e-3
    the last window's contraction stopped at up to 95x rtol; docs/benchmarks.md, "Krylov
    error estimate"). Costs ``O(w)`` matrices and one ``q x q`` difference per iterate.
    """

    def __init__(self, window: int = ERROR_WINDOW) -> None:
        self.window = window
        self._recent: collections.deque[NDArray[np.float64]] = collections.deque(maxlen=window + 1)
        self._decreases: list[float] = []  # Delta_j, j = w, w + 1, ...
        self._slowest = 0.0  # the largest rho_j < 1 so far

    def add(self, C_k: NDArray[np.float64]) -> float:
        """The estimate at ``C_k``, the next iterate."""
        w = self.window
        self._recent.append(C_k)
        if len(self._recent) <= w:
            return float("nan")
        self._decreases.append(float(np.linalg.norm(self._recent[0] - C_k)))
        if len(self._decreases) <= w:
            return float("nan")
        recent, before = self._decreases[-1], self._decreases[-1 - w]
        last = recent / before if before > 0 else 0.0
        if last < 1.0:
            self._slowest = max(self._slowest, last)
        if recent == 0.0:
            return 0.0
        rho = min(max(last, self._slowest), MAX_CONTRACTION)
        return ESTIMATE_SAFETY * recent * max(1.0, rho / (1.0 - rho))


def tail_estimate(history: list[NDArray[np.float64]], window: int = ERROR_WINDOW) -> float:
    """Estimated ``|C_k - C|_F`` of the last of the iterates ``history`` (:class:`ErrorTail`)."""
    tail = ErrorTail(window)
    estimate = float("nan")
    for C_k in history:
        estimate = tail.add(C_k)
    return estimate


def recurrence_drift(gram: NDArray[np.float64], tracked: NDArray[np.float64]) -> float:
    """``|gram - tracked|_F``: an iterate's Gram form against the recurrence's stiffness.

    The stiffness the energy decreases of the steps tracked and the Gram form of the final
    iterate differ by the round-off of the iterations.
    """
    return float(np.linalg.norm(gram - tracked))


def relative_error_estimate(C_k: NDArray[np.float64], tail: float) -> float:
    """``tail / (|C_k|_F - tail)``: relative to a lower bound of ``|C|_F`` (inf if none)."""
    lower = float(np.linalg.norm(C_k)) - tail
    return tail / lower if lower > 0 else float("inf")


# ------------------------------------------------------------------------- set-up
@dataclass(frozen=True)
class _LawSetup:
    """What one law's iteration is built from: a fresh set-up, or a law of a family."""

    system: FluctuationSystem
    #: the uniform field's ``G_0`` (rows, n_voigt) of the core contacts (the system's) and of
    #: the others; together every contact's (their Gram forms need no order of the rows)
    affine_core: NDArray[np.float64]
    affine_rest: NDArray[np.float64]
    #: the preconditioner of the (possibly prestressed) system and its assembled K (or None),
    #: for blocks of the given floating-point type
    preconditioner: Callable[[FluctuationSystem, sp.csr_matrix | None, type], iterative.Operator]
    #: the products with K = W^T W in the given floating-point type
    gram_product: Callable[[type], iterative.GramProduct]


def _fresh_setup(
    packing: Packing,
    kn: NDArray[np.float64],
    ks: NDArray[np.float64],
    name: str,
    length_scale: float,
    prestress: bool,
) -> _LawSetup:
    """The network, its reduction and system for the scaled ``kn``, ``ks``, built afresh.

    Only multigrid and prestress need the assembled matrix; the rest runs on ``K = W^T W``.
    The uniform field's ``G_0`` is the system's for the core contacts and is formed only
    for the others (rattlers', danglers' and finite clusters' contacts).
    """
    P = voigt_to_full(packing.dim)
    tang = ks > 0
    net = ContactNetwork.from_packing(
        packing, rotations=bool(tang.any()), length_scale=length_scale
    )
    reduction = reduce_network(net, tang)
    system = assemble_system(net, reduction, kn, ks, assemble=name == "amg" or prestress)

    def build(
        solved: FluctuationSystem, K: sp.csr_matrix | None, dtype: type
    ) -> iterative.Operator:
        return system_preconditioner(solved, packing, name, length_scale, K, dtype=dtype)

    return _LawSetup(
        system,
        system.fixed_energy_factor @ P,
        _uniform_field_outside_core(system, kn, ks, P),
        build,
        lambda dtype: iterative.GramProduct(iterative.as_type(system.matrix_free_operator, dtype)),
    )


def _uniform_field_outside_core(
    system: FluctuationSystem,
    kn: NDArray[np.float64],
    ks: NDArray[np.float64],
    P: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(rows, n_voigt) ``G_0`` of the contacts outside the core.

    Rattlers', danglers' and finite clusters' contacts, for the scaled ``kn``, ``ks`` (M,)
    of every contact; with the core's (:attr:`FluctuationSystem.fixed_energy_factor`) the
    uniform field of the network.
    """
    rest = np.flatnonzero(~system.reduction.core_c)
    others = system.network.subset(rest)
    sqK = contact_stiffness_tensors(others.normals, np.sqrt(kn[rest]), np.sqrt(ks[rest]))
    return (sqK @ others.affine_map() @ P).reshape(-1, P.shape[1])


class KrylovFamily:
    """The set-up shared by the laws of a sweep (:func:`sweep_krylov`).

    The first law that uses it builds the :class:`~granmod.calculators.discrete.
    LawFamilySystem` of the network (the reduction, the numbering of the unknowns, the
    normal and tangential parts of ``W`` and its products, of the affine field and of the
    preconditioner, :class:`~granmod.calculators.discrete.FamilyPreconditioner`). A later
    law takes its system as sums of those parts when it is on the same :class:`Packing`
    object, with the same preconditioner, its scaled ``Kn`` equal to the first law's and its
    scaled ``Ks`` a positive multiple ``beta`` of the first's (to 1e-12: a Ks/Kn sweep of
    one law); any other law is set up afresh, as without a family. Not for prestress or
    ``"amg"`` (each law's assembled matrix).
    """

    #: Relative tolerance of the proportionality of a law's stiffnesses to the first's.
    RTOL: ClassVar[float] = 1e-12

    def __init__(self) -> None:
        self._packing: Packing | None = None
        self._name = ""
        self._kn = np.empty(0)
        self._ks = np.empty(0)
        self._system: LawFamilySystem | None = None
        #: the uniform field outside the core, normal and tangential parts
        self._rest: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._preconditioner: FamilyPreconditioner | None = None
        self._products: tuple[iterative.GramProduct, iterative.GramProduct] | None = None

    def law_setup(
        self,
        packing: Packing,
        kn: NDArray[np.float64],
        ks: NDArray[np.float64],
        name: str,
        length_scale: float,
    ) -> _LawSetup | None:
        """The set-up of the law of scaled ``kn``, ``ks`` from the family's parts, or None."""
        if name not in FamilyPreconditioner.NAMES or not np.any(ks > 0):
            return None
        if self._system is None:
            self._build(packing, kn, ks, name, length_scale)
        beta = self._beta(packing, kn, ks, name)
        if beta is None:
            return None
        assert self._system is not None
        assert self._rest is not None
        root = float(np.sqrt(beta))
        system = self._system.at(beta)
        return _LawSetup(
            system,
            system.fixed_energy_factor @ voigt_to_full(packing.dim),
            self._rest[0] + root * self._rest[1],
            lambda _system, _K, dtype: self._family_preconditioner(packing, length_scale).at(
                beta, dtype
            ),
            lambda dtype: self._gram_product(root).astype(dtype),
        )

    def _build(
        self,
        packing: Packing,
        kn: NDArray[np.float64],
        ks: NDArray[np.float64],
        name: str,
        length_scale: float,
    ) -> None:
        """The reference law's (the first's) network, reduction, system and uniform field."""
        P = voigt_to_full(packing.dim)
        net = ContactNetwork.from_packing(packing, rotations=True, length_scale=length_scale)
        reduction = reduce_network(net, ks > 0)
        self._system = LawFamilySystem.build(net, reduction, kn, ks)
        zero = np.zeros_like(kn)
        self._rest = (
            _uniform_field_outside_core(self._system.normal, kn, zero, P),
            _uniform_field_outside_core(self._system.tangential, zero, ks, P),
        )
        self._packing, self._name, self._kn, self._ks = packing, name, kn, ks

    def _beta(
        self, packing: Packing, kn: NDArray[np.float64], ks: NDArray[np.float64], name: str
    ) -> float | None:
        """``beta`` with ``ks = beta ks_ref`` and ``kn = kn_ref``, or None if not of the family."""
        if packing is not self._packing or name != self._name or ks.shape != self._ks.shape:
            return None
        beta = float(ks.sum() / self._ks.sum())
        if not (beta > 0 and np.allclose(kn, self._kn, rtol=self.RTOL, atol=0.0)):
            return None
        return beta if np.allclose(ks, beta * self._ks, rtol=self.RTOL, atol=0.0) else None

    def _family_preconditioner(
        self, packing: Packing, length_scale: float
    ) -> FamilyPreconditioner:
        """The preconditioner's parts, built by the first law that iterates."""
        if self._preconditioner is None:
            assert self._system is not None
            self._preconditioner = FamilyPreconditioner(
                self._system, packing, self._name, length_scale
            )
        return self._preconditioner

    def _gram_product(self, root: float) -> iterative.GramProduct:
        """Products with ``W_n + root W_t`` from both parts' products, built once."""
        normal, tangential = self._gram_products()
        return normal.combined(tangential, root)

    def _gram_products(self) -> tuple[iterative.GramProduct, iterative.GramProduct]:
        """Products with both parts' ``W`` (sorted rows, transposes), built once."""
        if self._products is None:
            assert self._system is not None
            normal, tangential = iterative.GramProduct.of_one_pattern(
                [
                    part.matrix_free_operator
                    for part in (self._system.normal, self._system.tangential)
                ]
            )
            self._products = (normal, tangential)
        return self._products


# ------------------------------------------------------------------------ calculator
@dataclass
class _Iterate:
    iterations: int
    x: NDArray[np.float64]  # (ndof, n_voigt) in scaled units
    error_estimate: float
    history: list[NDArray[np.float64]]
    warm: bool = False  # started from ``KrylovCalculator.initial``
    setup_seconds: float = 0.0  # preconditioner and products built before the first step
    precision: str = "double"  # of the iterations: "double", "single" or "single+double"
    #: the estimated ``|C_k - C|_F`` behind ``error_estimate`` (scaled like ``history``; 0
    #: where the Krylov space became invariant, nan before ``2 w`` iterations)
    tail: float = float("nan")

    @property
    def affine(self) -> bool:
        """Iteration 0 from the affine field: the uniform-strain estimate itself."""
        return self.iterations == 0 and not self.warm


class KrylovCalculator(Calculator):
    """Krylov (Rayleigh-Ritz) estimate: a certified upper bound of the discrete stiffness.

    Parameters
    ----------
    law : LinearContactLaw
    rtol : float
        Stop when the estimated relative error of C (Frobenius norm of the Voigt matrix) is
        at most ``rtol``, in (0, 1).
    iterations : int or None
        A fixed number of iterations (0: the uniform-strain estimate); ``rtol`` then only
        labels the result.
    preconditioner : {"auto", "jacobi", "two-level", "amg", "none"}
    max_iter : int
        Largest number of iterations before :class:`ConvergenceError`.
    zero_modulus_rtol : float
        As for ``discrete``: modes of C below this fraction of the uniform-strain scale are
        mechanisms (exactly 0, :class:`MechanismWarning`).
    prestress : bool
        As for ``discrete``: add the geometric stiffness of the contact forces the law
        records (law ``hertz-mindlin``); iteration 0 is then ``uniform`` with ``prestress``,
        products go through the assembled matrix (``K`` is more than ``W^T W``), and the
        bound holds while the prestressed network is stable (its Hessian positive
        semi-definite on the fluctuations).
    precision : {"auto", "double", "single"}
        Floating-point type of the iterations' tall blocks and sparse products (``W``, the
        block-Jacobi inverse, the coarse space; the ``q x q`` matrices of block CG and the
        coarse factor stay double). The reported stiffness is always the Gram form of the
        final iterate in double precision, an upper bound whatever the iterations' round-off;
        in single precision its distance from the stiffness the iterations tracked (the
        recurrence's drift) is added to the error estimate, and where the sum exceeds
        ``rtol`` the iteration goes on in double precision from the single-precision iterate
        (diagnostic ``precision``: ``"single"``, ``"double"`` or ``"single+double"``).
        ``"auto"``: single in ``rtol`` mode for ``rtol`` at least :attr:`single_min_rtol`,
        systems of at least :attr:`single_min_dof` unknowns with every contact frictional and
        Ks/Kn at least :attr:`single_min_ks_kn`, without prestress and other than with
        ``"amg"``; double otherwise.

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> from granmod.laws import LinearContactLaw
    >>> calc = KrylovCalculator(LinearContactLaw(1.0, 0.5), rtol=1e-8).compute(hexagonal(3, 3))
    >>> bool(calc.result["upper_bound"])
    True
    """

    name: ClassVar[str] = "krylov"
    #: Voigt stiffness ``C_k`` of every iterate of the last :meth:`compute` (raw, before the
    #: zero modes are cleaned; ``C_k = C_{k-1} - D_k / V`` from the energy decrease of each
    #: step): ``[C_0 (uniform), C_0 of the core, C_1, ...]``.
    history: list[NDArray[np.float64]]
    #: A warm start: the final iterate (:attr:`solution`) of this calculator class on the
    #: same network under a neighbouring law (e.g. the next smaller Ks/Kn of a sweep). Used
    #: in ``rtol`` mode only, where it has the shape of the system's unknowns and the
    #: network has no prestress: block CG then starts from it instead of the affine field
    #: (every iterate is still an admissible field, so ``C_k`` stays an upper bound);
    #: diagnostic ``warm_start``. None (the default): start from the affine field.
    initial: NDArray[np.float64] | None = None
    #: The set-up shared with the other laws of a sweep (:class:`KrylovFamily`, given by
    #: :func:`sweep_krylov`); None (the default): every set-up is built afresh.
    family: KrylovFamily | None = None
    #: The final iterate of the last :meth:`compute` in the reduced unknowns (scaled), for
    #: :attr:`initial` of the next law; None before.
    solution: NDArray[np.float64] | None = None
    #: ``preconditioner="auto"``: ``two-level`` (the fastest measured at rtol 1e-3 to 1e-1,
    #: where its error estimate held in all but one of 60 replayed stops, 1.35x), and below
    #: :attr:`auto_tight_rtol` ``amg``, whose error decays regularly enough for the estimate
    #: at tight tolerances (docs/benchmarks.md, "Krylov error estimate").
    auto: ClassVar[dict[int, str]] = {2: "two-level", 3: "two-level"}
    auto_tight: ClassVar[str] = "amg"
    auto_tight_rtol: ClassVar[float] = 1e-3
    #: ``precision="auto"`` iterates in single precision from this ``rtol`` (the energy
    #: error of a single-precision iterate is far below it), from this many unknowns (below,
    #: the iterations are not bound by memory traffic), and with every contact frictional at
    #: Ks/Kn at least ``single_min_ks_kn`` (no soft modes near the round-off of a product);
    #: docs/benchmarks.md, "Krylov in single precision".
    single_min_rtol: ClassVar[float] = 1e-3
    single_min_dof: ClassVar[int] = 100_000
    single_min_ks_kn: ClassVar[float] = 1e-4
    default_parameters: ClassVar[dict[str, Any]] = {
        "rtol": 1e-2,
        "iterations": None,
        "preconditioner": "auto",
        "max_iter": 10_000,
        "zero_modulus_rtol": 1e-18,
        "prestress": False,
        "precision": "auto",
    }

    option_specs: ClassVar[dict[str, Option]] = {
        "rtol": FRACTION,
        "iterations": Option.integer(low=0, nullable=True),
        "preconditioner": Option.choice(*PRECONDITIONERS),
        "max_iter": Option.integer(low=1),
        "zero_modulus_rtol": FRACTION,
        "prestress": Option.boolean(),
        "precision": Option.choice(*PRECISIONS),
    }

    @iterative.reused_heap()
    def calculate(
        self, packing: Packing, strains: NDArray[np.float64] | None
    ) -> CalculationOutput:
        """Stiffness (upper bound), and the fields of the trial field for ``strains``.

        Its large temporaries reuse freed heap memory (:func:`granmod.iterative.reused_heap`).
        """
        prm = self.parameters
        t0 = time.perf_counter()
        d = packing.dim
        P = voigt_to_full(d)
        kn, ks = self.law.per_contact(packing)
        R0 = float(packing.radii.mean())
        k0 = float(kn.mean())
        kn_s, ks_s = kn / k0, ks / k0
        unit = k0 * R0**2 / packing.volume
        name = self._preconditioner_name(d)
        prestress = bool(prm["prestress"])
        setup = None
        if self.family is not None and not prestress:
            setup = self.family.law_setup(packing, kn_s, ks_s, name, R0)
        if setup is None:
            setup = _fresh_setup(packing, kn_s, ks_s, name, R0, prestress)
        net, reduction = setup.system.network, setup.system.reduction
        system = setup.system
        force = self.law.contact_forces(packing) / (k0 * R0) if prestress else None
        if force is not None:
            system = add_prestress(system, force)
            setup = replace(setup, system=system)

        # iteration 0: the affine field of the whole network (the uniform-strain estimate)
        gram_core = iterative.tall_gram(setup.affine_core, setup.affine_core)[0]
        gram0 = gram_core + iterative.tall_gram(setup.affine_rest, setup.affine_rest)[0]
        s_ref = iterative.norm_of_gram(gram0)  # |G_0|_2, the springs' scale
        C0 = unit * gram0
        geometric_all = None if force is None else pair_hessian(net.branch, 0.0, force)
        if geometric_all is not None:
            C0 += unit * (P.T @ uniform_geometric_energy(net.branch, geometric_all) @ P)
        t1 = time.perf_counter()
        precision = self.precision_of(system, name, kn_s, ks_s)
        it = self._iterate(setup, C0, gram_core, P, unit, precision)
        t2 = time.perf_counter()
        C, mech, R = self._stiffness(system, it, setup, s_ref, geometric_all)
        if it.precision == "single" and not it.affine:
            t_check = time.perf_counter()
            it = self._checked_single(setup, it, R, C0, gram_core, P, unit)
            if it.precision != "single":  # went on in double precision
                C, mech, R = self._stiffness(system, it, setup, s_ref, geometric_all)
            t2 += time.perf_counter() - t_check  # the continuation is iteration time
        self.history = it.history
        self.solution = None if it.affine else it.x
        fields: dict[str, NDArray[np.float64]] = {}
        if strains is not None:
            fields = self._fields(packing, system, it, (kn, ks), strains, geometric_all)
        t3 = time.perf_counter()
        warn_mechanisms(mech, d, prm["zero_modulus_rtol"])
        diag = network_diagnostics(packing, net, reduction, kn_s, ks_s, mech)
        diag.update(
            {
                "n_dof": system.ndof,
                "iterations": it.iterations,
                "error_estimate": it.error_estimate,
                "upper_bound": True,
                "warm_start": int(it.warm),
                "preconditioner": name,
                "precision": it.precision,
                # the preconditioner and W^T are set up in _iterate: set-up, not iterations
                "time_setup": t1 - t0 + it.setup_seconds,
                "time_iterations": t2 - t1 - it.setup_seconds,
                "time_fields": t3 - t2,
            }
        )
        return CalculationOutput(stiffness=unit * C, fields=fields, diagnostics=diag)

    def _stiffness(
        self,
        system: FluctuationSystem,
        it: _Iterate,
        setup: _LawSetup,
        s_ref: float,
        geometric_all: NDArray[np.float64] | None,
    ) -> tuple[NDArray[np.float64], Any, NDArray[np.float64]]:
        """The Gram (energy) form of the final iterate (scaled), cleaned of zero modes.

        Iteration 0 is the affine field of every contact, a later one the core's trial field
        ``G_0 + W x``; with prestress the geometric energy of its centres' motion is added
        (every contact's at iteration 0, as for ``uniform``). Also returns the triangle
        ``R`` (n_voigt, n_voigt) of the energy factor, ``R^T R`` its raw Voigt Gram form.
        """
        d = system.network.dim
        P = voigt_to_full(d)
        Q = np.linalg.pinv(P)  # full strain -> Voigt (engineering shear)
        if it.affine:
            G = np.concatenate([setup.affine_core, setup.affine_rest])
        else:
            G = system.energy_factor(it.x, P)
        rtol = self.parameters["zero_modulus_rtol"]
        R = np.asarray(np.linalg.qr(G, mode="r"))
        C, mech = _clean_stiffness(R @ Q, d, rtol, s_ref)
        if geometric_all is not None and it.affine:
            C = C + uniform_geometric_energy(system.network.branch, geometric_all)
        elif system.geometric is not None:
            C = C + _prestress_energy(system, it.x @ Q, mech, d)[1]
        return C, mech, R

    def _fields(
        self,
        packing: Packing,
        system: FluctuationSystem,
        it: _Iterate,
        stiffnesses: tuple[NDArray[np.float64], NDArray[np.float64]],
        strains: NDArray[np.float64],
        geometric_all: NDArray[np.float64] | None,
    ) -> dict[str, NDArray[np.float64]]:
        """Fields of the trial field (physical units) for the (L, d, d) mean ``strains``.

        ``stiffnesses`` are the contacts' ``(kn, ks)`` in the law's unit.
        """
        d = packing.dim
        Q = np.linalg.pinv(voigt_to_full(d))
        kn, ks = stiffnesses
        k0, R0 = float(kn.mean()), float(packing.radii.mean())
        xp = system.particle_field(it.x @ Q)
        if not it.affine:
            xp = reconstruct(packing, system, xp, R0)
        eps = np.asarray(strains, float)  # the antisymmetric part is a rigid rotation
        eps = 0.5 * (eps + np.swapaxes(eps, 1, 2))
        loaded = np.ones(packing.n_contacts, bool) if it.affine else None
        fields = network_fields(packing, system, xp, kn, ks, eps, R0, loaded=loaded)
        if geometric_all is not None and it.affine:  # the uniform estimate's forces
            add_uniform_geometric_forces(fields, packing, geometric_all, eps, scale=k0)
        elif system.geometric is not None:
            prestress_fields(fields, packing, system, xp, eps, k0, R0)
        return fields

    # ------------------------------------------------------------------- stages
    def _preconditioner_name(self, dim: int) -> str:
        name = str(self.parameters["preconditioner"])
        if name != "auto":
            return name
        tight = (
            self.parameters["iterations"] is None
            and self.parameters["rtol"] < self.auto_tight_rtol
        )
        return self.auto_tight if tight else self.auto[dim]

    def precision_of(
        self,
        system: FluctuationSystem,
        preconditioner: str,
        kn: NDArray[np.float64],
        ks: NDArray[np.float64],
    ) -> str:
        """``"single"`` or ``"double"``: the iterations' precision (option ``precision``).

        ``kn``, ``ks`` (M,) are every contact's stiffnesses; ``"auto"`` as in the class
        docstring.
        """
        prm = self.parameters
        if prm["precision"] == "single" and system.geometric is not None:
            raise ParameterError(
                "krylov: precision='single' with prestress is not available (the products "
                "go through the assembled matrix, prestress included); use 'double'"
            )
        if prm["precision"] != "auto":
            return str(prm["precision"])
        fits = (
            prm["iterations"] is None
            and prm["rtol"] >= self.single_min_rtol
            and system.geometric is None
            and preconditioner != "amg"
            and system.ndof >= self.single_min_dof
            and bool(np.all(ks >= self.single_min_ks_kn * kn))
        )
        return "single" if fits else "double"

    def _checked_single(
        self,
        setup: _LawSetup,
        it: _Iterate,
        R: NDArray[np.float64],
        C0: NDArray[np.float64],
        gram_core: NDArray[np.float64],
        P: NDArray[np.float64],
        unit: float,
    ) -> _Iterate:
        """A single-precision iterate with the recurrence's drift in its error estimate.

        The stiffness the iterations tracked (``history[-1]``, from the energy decrease of
        each step) and the Gram form of the final iterate ``unit R^T R`` (double) differ by
        the round-off of single precision; that distance joins the tail of the estimate
        (``|C_gram - C| <= |C_gram - C_k| + |C_k - C|``). Where the sum exceeds ``rtol`` (in
        ``rtol`` mode), the iteration goes on in double precision from the iterate.
        """
        gram = unit * (R.T @ R)
        tail = it.tail + recurrence_drift(gram, it.history[-1])
        estimate = relative_error_estimate(gram, tail)
        if self.parameters["iterations"] is not None or estimate <= self.parameters["rtol"]:
            return replace(it, error_estimate=estimate, tail=tail)
        more = self._iterate(setup, C0, gram_core, P, unit, "double", start=it.x)
        return _Iterate(
            it.iterations + more.iterations,
            more.x,
            more.error_estimate,
            it.history + more.history[2:],
            warm=it.warm,
            setup_seconds=it.setup_seconds + more.setup_seconds,
            precision="single+double",
            tail=more.tail,
        )

    def _iterate(
        self,
        setup: _LawSetup,
        C0: NDArray[np.float64],
        gram_core: NDArray[np.float64],
        P: NDArray[np.float64],
        unit: float,
        precision: str = "double",
        start: NDArray[np.float64] | None = None,
    ) -> _Iterate:
        """Block CG until the error estimate is below ``rtol`` (or ``iterations`` are done).

        ``gram_core`` is ``G_0^T G_0`` of the core's uniform field (:attr:`_LawSetup.
        affine_core`), the energy form at the affine field of the core before prestress.
        The tall blocks are of the ``precision`` (``"single"``, ``"double"``); ``start``
        (ndof, n_voigt): the iterate to go on from (default: :attr:`initial` where it
        applies, else the affine field).
        """
        t_start = time.perf_counter()
        prm = self.parameters
        system = setup.system
        fixed = prm["iterations"]
        nv = P.shape[1]
        x = np.zeros((system.ndof, nv))
        history = [C0]
        if fixed == 0 or system.ndof == 0:
            return _Iterate(0, x, float("nan") if fixed == 0 else 0.0, history)
        dtype = np.float32 if precision == "single" else np.float64
        K = system.stiffness_matrix() if system.upper is not None else None
        # products with K = W^T W through W (the assembled K with prestress), built beside
        # the preconditioner
        if system.geometric is not None:
            assert K is not None
            product: iterative.Operator = K.dot
            M = setup.preconditioner(system, K, dtype)
        else:
            product, M = iterative.built_concurrently(
                lambda: setup.gram_product(dtype), lambda: setup.preconditioner(system, K, dtype)
            )
        # the Gram form of the iterate from the energy decrease of each step (q x q):
        # C_k = C_{k-1} - D_k
        core0 = gram_core
        if system.geometric is not None:
            centres = system.centre_relative_displacements(np.zeros((system.ndof, P.shape[0])))
            core0 = core0 + P.T @ geometric_energy(centres, system.geometric)[0] @ P
        history = [C0, unit * core0]
        limit = int(fixed) if fixed is not None else int(prm["max_iter"])
        k, est, tail_k = 0, float("nan"), float("nan")
        rhs = system.rhs @ P
        setup_seconds = time.perf_counter() - t_start
        x0 = self._warm_start(system, nv) if start is None else np.asarray(start, float)
        if x0 is not None:  # E(X) = X^T K X - X^T B - B^T X; C(X) = C(0) + unit E(X)
            r0 = rhs - product(x0.astype(dtype)).astype(np.float64)
            energy = -(x0.T @ (rhs + r0))
            history = [C0, unit * (core0 + 0.5 * (energy + energy.T))]
            rhs = r0
        iterates = iterative.block_conjugate_gradients(product, M, rhs.astype(dtype), limit)
        tail = ErrorTail()
        tail.add(history[1])
        nnz = K.nnz if K is not None else system.matrix_free_operator.nnz
        with iterative.threads_for_sparse_products(nnz):
            for k, (x, _residual, decrease) in enumerate(iterates, start=1):  # noqa: B007
                history.append(history[-1] - unit * decrease)
                tail_k = tail.add(history[-1])
                est = relative_error_estimate(history[-1], tail_k)
                progress.report(f"iteration {k}, estimated error {est:.2g} (rtol {prm['rtol']:g})")
                if fixed is None and est <= prm["rtol"]:
                    break
            else:
                if k < limit:  # the Krylov space became invariant: x is the exact solution
                    est = tail_k = 0.0
                elif fixed is None:
                    raise ConvergenceError(
                        f"krylov: estimated relative error {est:.3g} above rtol "
                        f"{prm['rtol']:.3g} after max_iter={limit} iterations"
                    )
        x = x.astype(np.float64)
        if x0 is not None:
            x = x0 + x if k else x0
        return _Iterate(
            k, x, est, history, warm=x0 is not None, setup_seconds=setup_seconds,
            precision=precision, tail=tail_k,
        )  # fmt: skip

    def _warm_start(self, system: FluctuationSystem, nv: int) -> NDArray[np.float64] | None:
        """:attr:`initial` where it applies (``rtol`` mode, its shape, no prestress)."""
        x0 = self.initial
        if x0 is None or self.parameters["iterations"] is not None:
            return None
        if system.geometric is not None or x0.shape != (system.ndof, nv):
            return None
        return np.array(x0, dtype=float)


# ---------------------------------------------------------------------------- sweeps
def sweep_krylov(
    packing: Packing,
    laws: Sequence[LinearContactLaw],
    fields: bool = False,
    loads: tuple[list[str], NDArray[np.float64]] | None = None,
    **parameters: Any,
) -> list[xr.Dataset]:
    """Krylov results of one network for several contact laws (e.g. a Ks/Kn sweep).

    Each law after the first starts block CG from the solutions of the laws before it
    (:attr:`KrylovCalculator.initial`: :func:`~granmod.calculators.base.secant_start` in the
    logarithm of the ratio of the mean ``Ks`` to the mean ``Kn``, sweeps being spaced evenly
    in it), so that it needs fewer iterations to the same ``rtol``: 4 to 17 fewer per law
    over half-decade steps of Ks/Kn on a synthetic 3D network of 97 556 spheres
    (docs/benchmarks.md, "Ks/Kn sweeps with krylov"). Every result is still an upper
    bound with its own error estimate; it differs from a fresh :class:`KrylovCalculator`
    computation by at most about ``rtol`` (another admissible field), not to round-off. A
    law whose unknowns differ (``Ks = 0`` drops the rotations) starts from the affine field.
    The laws share one set-up (:class:`KrylovFamily`: the network's reduction, numbering and
    the normal and tangential parts of its operators, docs/theory.md §8), so that a later
    law of a Ks/Kn sweep builds only its preconditioner's inverse blocks and coarse factor.

    Parameters
    ----------
    packing : Packing
        The network.
    laws : sequence of LinearContactLaw
        Contact laws, in the order computed (increasing Ks/Kn for a sweep).
    fields : bool
        Also compute the fields of ``loads``.
    loads : (names, (L, d, d) array), optional
        Load cases of the fields (default: the standard load cases).
    **parameters
        :class:`KrylovCalculator` parameters (``rtol``; ``iterations`` turns the warm starts
        off: a fixed count means the count from the affine field).

    Returns
    -------
    list of xarray.Dataset
        One result per law (diagnostic ``warm_start``).

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> from granmod.laws import LinearContactLaw
    >>> laws = [LinearContactLaw.from_ratio(1.0, r) for r in (0.1, 0.3)]
    >>> [int(ds["warm_start"]) for ds in sweep_krylov(hexagonal(4, 4), laws, rtol=1e-6)]
    [0, 1]
    """
    results: list[xr.Dataset] = []
    solved: list[tuple[float, NDArray[np.float64]]] = []
    family = KrylovFamily()
    with iterative.reused_heap():  # one heap for all laws: their blocks have equal sizes
        for law in laws:
            ratio = float(np.mean(law.ks) / np.mean(law.kn))
            calc = KrylovCalculator(law, **parameters)
            calc.initial = secant_start(solved, ratio, log=True)
            calc.family = family
            results.append(calc.compute(packing, fields=fields, loads=loads).result)
            if calc.solution is not None:
                solved.append((ratio, calc.solution))
            else:  # no iterate (zero unknowns): no neighbour for the next
                solved.clear()
    return results


__all__ = [
    "AGGREGATE_SIZE",
    "ERROR_WINDOW",
    "ESTIMATE_SAFETY",
    "MAX_AGGREGATES",
    "PRECISIONS",
    "PRECONDITIONERS",
    "ErrorTail",
    "KrylovCalculator",
    "KrylovFamily",
    "recurrence_drift",
    "relative_error_estimate",
    "sweep_krylov",
    "tail_estimate",
]
