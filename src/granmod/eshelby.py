r"""Hill polarisation and Eshelby tensors of an ellipse (2D) or ellipsoid (3D).

An ellipsoidal inclusion with a uniform eigenstrain :math:`\varepsilon^*` in an infinite
homogeneous medium of stiffness ``C`` (major symmetry only, on the non-symmetric strain space
of :mod:`granmod.tensors`) has a uniform interior strain
:math:`\Delta\varepsilon_{pq} = E_{pqrs}\,\varepsilon^*_{rs}` (eqn 51 of the paper).

Derivation (docs/theory.md §7.1; the paper's eqn 65 places the indices of ``B`` differently)
-----------------------------------------------------------------------------------------
With :math:`\varepsilon_{kl} = \partial\phi_l/\partial x_k` and
:math:`\sigma_{ij} = C_{ijkl}(\varepsilon_{kl} - \varepsilon^*_{kl})`, equilibrium
:math:`\sigma_{ij,i} = 0` reads :math:`C_{ijkl}\phi_{l,ki} = C_{ijkl}\varepsilon^*_{kl,i}`. In
Fourier space (:math:`\partial_k \to \mathrm{i}\xi_k`) this is
:math:`A_{jl}(\xi)\hat\phi_l = -\mathrm{i}\,\xi_i C_{ijrs}\hat\varepsilon^*_{rs}` with the
acoustic tensor :math:`A_{jl}(\xi) = C_{ijkl}\xi_i\xi_k` (symmetric by the major symmetry), so
:math:`\hat\varepsilon_{pq} = \mathrm{i}\xi_p\hat\phi_q = \xi_p A^{-1}_{qj}\xi_i\,C_{ijrs}
\hat\varepsilon^*_{rs}`. For an ellipsoid of semi-axes :math:`a_i` (along the coordinate
axes) the interior value is the mean of this degree-0 homogeneous kernel over the unit
circle/sphere :math:`\zeta` with :math:`\xi_i = \zeta_i / a_i`:

.. math::

    P_{pqij} = \langle \xi_p\,[A(\xi)^{-1}]_{qj}\,\xi_i \rangle, \qquad E = P\,C .

``P`` (the Hill polarisation, units 1/stiffness) is symmetric as a ``d² x d²`` matrix
(:math:`P_{pqij} = P_{ijpq}` because ``A`` is symmetric) and exists whenever every
:math:`A(\xi)` is invertible, even when ``C`` itself is singular on the antisymmetric
strains (``Ks = 0``). ``E`` is dimensionless.

Quadrature
----------
2D: the trapezoid rule in :math:`\theta` (:math:`\zeta = (\cos\theta, \sin\theta)`); the
integrand is smooth and periodic, so the rule converges exponentially. 3D: a product rule,
Gauss-Legendre in :math:`\cos\varphi` times the trapezoid rule in :math:`\theta` (``2 n``
points for ``n`` Gauss nodes), spectrally convergent. Both use the symmetry
:math:`\xi \to -\xi` of the kernel to evaluate half the nodes. The error estimate is the
largest entry of the difference to the rule of half the order (an over-estimate once the rule
has converged). By default the order is doubled until the estimate is below
``rtol * max|P|`` (or stops decreasing at the round-off floor).

Closed forms
------------
For an isotropic medium :math:`C = a\,\delta_{ij}\delta_{kl} + b\,\delta_{ik}\delta_{jl} +
c\,\delta_{il}\delta_{jk}` (the standard one has ``a = lambda``, ``b = c = mu``; ``b != c``
is an isotropic medium with a rotational stiffness), :math:`A(\xi) = b|\xi|^2 I +
(a + c)\xi\xi`, hence with :math:`n = \xi/|\xi|`

.. math::

    P_{pqij} = \frac{1}{b}\,\delta_{qj}\,W_{pi} - \frac{a + c}{b\,(a + b + c)}\,M_{pqij},
    \qquad W = \langle n n\rangle,\; M = \langle n n n n\rangle,

with the shape moments in closed form for the circle/sphere (``W = I/d``,
``M = (δδ + δδ + δδ)/(d(d + 2))``), the ellipse (``W_11 = a2/(a1 + a2)``,
``M_1122 = a1 a2 / (2 (a1 + a2)²)``) and the spheroid (elementary functions). These forms,
antisymmetric (rotational) block included, are what the quadrature converges to, and they are
used automatically when ``C`` is isotropic to a relative tolerance of ``1e-12``.

A 2D medium with 2D bulk modulus ``K`` and shear modulus ``G`` is plane strain with
``lambda = K - G``, ``mu = G`` and Poisson's ratio ``nu = lambda / (2 (lambda + mu))``: the 2D
Eshelby tensor of a circle or ellipse is the in-plane part of the plane-strain one of Mura's
book (for the circle ``S_1111 = (5 - 4 nu)/(8 (1 - nu))``, ...).

Examples
--------
>>> from granmod.tensors import isotropic_stiffness
>>> E = eshelby_tensor(isotropic_stiffness(2, 2.0, 1.0))   # nu = 1/4
>>> round(float(E[0, 0]), 12)                               # (5 - 4 nu) / (8 (1 - nu))
0.666666666667
"""

from __future__ import annotations

import math
from functools import lru_cache
from itertools import product

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConvergenceError, ParameterError
from .tensors import as_matrix, check_dim

__all__ = [
    "eshelby_tensor",
    "hill_polarization",
    "isotropic_coefficients",
    "isotropic_eshelby",
    "isotropic_hill_polarization",
    "shape_moments",
]

#: Relative tolerance below which a stiffness is treated as isotropic.
ISOTROPY_RTOL = 1e-12
#: Default target of the adaptive rule (largest entry of the error estimate over max|P|).
DEFAULT_RTOL = 1e-13
#: Starting and largest orders of the adaptive rules (2D: points on the circle; 3D: Gauss
#: nodes in cos(phi), with twice as many trapezoid points in theta).
_START = {2: 64, 3: 16}
_MAX = {2: 2**18, 3: 1024}


# --------------------------------------------------------------------------- helpers
def _check_C(C: ArrayLike) -> tuple[NDArray[np.float64], int]:
    """Validated C; round-off asymmetry (below 1e-10 max|C|) is removed."""
    C = np.asarray(C, dtype=float)
    if C.ndim < 2 or C.shape[-1] != C.shape[-2]:
        raise ParameterError(f"C must be a (..., d², d²) matrix, got shape {C.shape}")
    d = math.isqrt(C.shape[-1])
    if d * d != C.shape[-1] or d not in (2, 3):
        raise ParameterError(f"C must be (4, 4) in 2D or (9, 9) in 3D, got shape {C.shape}")
    if not np.all(np.isfinite(C)):
        raise ParameterError("C has non-finite entries")
    scale = np.max(np.abs(C))
    CT = np.swapaxes(C, -1, -2)
    asym = float(np.max(np.abs(C - CT)))
    if asym > 1e-10 * scale:
        raise ParameterError(
            "C must have the major symmetry C_ijkl = C_klij (C == C.T);"
            f" max|C - C.T| = {asym:.3g}, max|C| = {scale:.3g}"
        )
    return (0.5 * (C + CT) if asym > 0 else C), d


def _check_axes(dim: int, semi_axes: ArrayLike | None) -> NDArray[np.float64]:
    if semi_axes is None:
        return np.ones(dim)
    a = np.asarray(semi_axes, dtype=float).reshape(-1)
    if a.shape != (dim,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ParameterError(f"semi_axes must be {dim} positive lengths, got {semi_axes!r}")
    return a / a.max()


def _gauss_legendre(n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss-Legendre nodes and weights on [-1, 1], by Newton's method on the recurrence.

    ``numpy.polynomial.legendre.leggauss`` (and ``scipy.special.roots_legendre``) lose
    accuracy in the weights above ~100 nodes (moments wrong by ~3e-14 at 400 nodes); this
    keeps them at round-off, which the 1e-14 targets of the 3D rule need.
    """
    k = np.arange(1, n + 1)
    x = np.cos(np.pi * (k - 0.25) / (n + 0.5))
    for _ in range(100):
        p0, p1 = np.ones_like(x), x.copy()
        for j in range(2, n + 1):
            p0, p1 = p1, ((2 * j - 1) * x * p1 - (j - 1) * p0) / j
        dp = n * (x * p1 - p0) / (x * x - 1)
        dx = p1 / dp
        x = x - dx
        if np.max(np.abs(dx)) < 1e-16:
            break
    p0, p1 = np.ones_like(x), x.copy()
    for j in range(2, n + 1):
        p0, p1 = p1, ((2 * j - 1) * x * p1 - (j - 1) * p0) / j
    dp = n * (x * p1 - p0) / (x * x - 1)
    if n % 2:
        x[n // 2] = 0.0  # the middle node, exactly
    return x[::-1].copy(), (2.0 / ((1 - x * x) * dp * dp))[::-1].copy()


@lru_cache(maxsize=64)
def _directions(dim: int, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit directions ``zeta`` (m, d) and weights (m,) summing to 1 of the order-``n`` rule.

    Only one of each pair ``±zeta`` is kept (the kernel is even), with doubled weight.
    """
    if dim == 2:
        if n % 2 == 0:
            t = 2 * np.pi * np.arange(n // 2) / n
        else:
            t = 2 * np.pi * np.arange(n) / n
        z = np.stack([np.cos(t), np.sin(t)], axis=1)
        return z, np.full(len(t), 1.0 / len(t))
    x, w = _gauss_legendre(n)
    keep = x >= 0
    x, w = x[keep], np.where(x[keep] == 0, w[keep] / 2, w[keep])
    nt = 2 * n
    t = 2 * np.pi * np.arange(nt) / nt
    s = np.sqrt(1 - x**2)
    z = np.stack(
        [
            (s[:, None] * np.cos(t)).ravel(),
            (s[:, None] * np.sin(t)).ravel(),
            np.repeat(x, nt),
        ],
        axis=1,
    )
    return z, np.repeat(w / nt, nt)


def _quadrature(C: NDArray[np.float64], d: int, a: NDArray[np.float64], n: int):
    """Order-``n`` rule for P; C is (..., d², d²). Returns (..., d², d²)."""
    z, w = _directions(d, n)
    xi = z / a
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)  # kernel is homogeneous of degree 0
    C4 = C.reshape(*C.shape[:-2], d, d, d, d)
    A = np.einsum("...ijkl,mi,mk->...mjl", C4, xi, xi, optimize=True)
    det = np.linalg.det(A)
    scale = np.max(np.abs(A), axis=(-1, -2)) ** d
    if np.any(~(np.abs(det) > 1e-13 * scale)):
        raise ParameterError(
            "the acoustic tensor A_jl = C_ijkl xi_i xi_k of C is singular for some direction"
            " xi; the Hill polarisation does not exist (is C positive on symmetric strains?)"
        )
    Ainv = np.linalg.inv(A)
    XX = np.einsum("m,mp,mi->mpi", w, xi, xi)
    P = np.einsum("mpi,...mqj->...pqij", XX, Ainv, optimize=True)
    return P.reshape(*C.shape)


def _adaptive(C, d, a, n_quad, rtol):
    """P and its error estimate (largest entry of P_n - P_{n/2})."""
    if n_quad is not None:
        n = int(n_quad)
        if n < 2:
            raise ParameterError(f"n_quad must be an integer >= 2, got {n_quad!r}")
        P = _quadrature(C, d, a, n)
        err = float(np.max(np.abs(P - _quadrature(C, d, a, max(n // 2, 1)))))
        return P, err, n
    n = _START[d]
    P_low = _quadrature(C, d, a, n // 2)
    P = _quadrature(C, d, a, n)
    err = float(np.max(np.abs(P - P_low)))
    while True:
        size = float(np.max(np.abs(P)))
        if err <= rtol * size:
            return P, err, n
        if n >= _MAX[d]:
            raise ConvergenceError(
                f"Hill polarisation quadrature: error estimate {err:.3g} (relative"
                f" {err / size:.3g}) above rtol={rtol:g} at the largest order n_quad={n};"
                " C too anisotropic or semi_axes too elongated"
            )
        n *= 2
        P_new = _quadrature(C, d, a, n)
        err_new = float(np.max(np.abs(P_new - P)))
        # round-off floor: converged rule whose estimate stopped decreasing
        floor = err_new > 0.25 * err and err_new < 1e-9 * size
        P, err = P_new, err_new
        if floor:
            return P, err, n


# --------------------------------------------------------------------------- closed forms
def _basis(d: int) -> NDArray[np.float64]:
    """The three isotropic tensors d_ij d_kl, d_ik d_jl, d_il d_jk as (3, d², d²)."""
    e = np.eye(d)
    return np.stack(
        [
            as_matrix(np.einsum("ij,kl->ijkl", e, e)),
            as_matrix(np.einsum("ik,jl->ijkl", e, e)),
            as_matrix(np.einsum("il,jk->ijkl", e, e)),
        ]
    )


def isotropic_coefficients(
    C: ArrayLike, rtol: float = ISOTROPY_RTOL
) -> tuple[float, float, float] | None:
    """Coefficients ``(a, b, c)`` if ``C = a d_ij d_kl + b d_ik d_jl + c d_il d_jk``, else None.

    Parameters
    ----------
    C : array_like, shape (d², d²)
        Stiffness on the non-symmetric strain space.
    rtol : float
        Largest residual of the least-squares fit, relative to the norm of ``C``.

    Returns
    -------
    tuple of float or None
        ``(a, b, c)`` in the units of ``C``; the standard isotropic tensor has ``a = lambda``,
        ``b = c = mu``.
    """
    C, d = _check_C(C)
    if C.ndim != 2:
        return None
    B = _basis(d).reshape(3, -1).T
    coef, *_ = np.linalg.lstsq(B, C.ravel(), rcond=None)
    res = np.linalg.norm(B @ coef - C.ravel())
    if res > rtol * np.linalg.norm(C):
        return None
    return float(coef[0]), float(coef[1]), float(coef[2])


def _spheroid_integrals(k: float) -> tuple[float, float]:
    """``I1 = int_0^1 x²/(1+k x²) dx`` and ``I2 = int_0^1 x⁴/(1+k x²)² dx`` (k > -1)."""
    if abs(k) < 0.5:
        nn = np.arange(80)
        p = (-k) ** nn
        return float(np.sum(p / (2 * nn + 3))), float(np.sum((nn + 1) * p / (2 * nn + 5)))
    r = math.sqrt(abs(k))
    F = math.atan(r) / r if k > 0 else math.atanh(r) / r
    G = 0.5 * (1.0 / (1.0 + k) + F)
    return (1.0 - F) / k, (1.0 - 2.0 * F + G) / k**2


def _fully_symmetric(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Fully symmetric 4th-order tensor with ``M_iiii = m[i, i]``, ``M_iijj = m[i, j]``."""
    d = len(m)
    M = np.zeros((d, d, d, d))
    for idx in product(range(d), repeat=4):
        vals = sorted(idx)
        if vals[0] == vals[1] and vals[2] == vals[3]:
            M[idx] = m[vals[0], vals[2]]
    return M


def shape_moments(
    dim: int, semi_axes: ArrayLike | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Closed-form shape moments ``W = <n n>`` and ``M = <n n n n>``, ``n = xi/|xi|``.

    The mean is over the unit circle/sphere ``zeta`` with ``xi_i = zeta_i / a_i``.

    Parameters
    ----------
    dim : int
        2 or 3.
    semi_axes : array_like, optional
        Semi-axes along the coordinate axes (any length unit; only ratios matter). Default:
        circle/sphere.

    Returns
    -------
    (W, M) : (d, d) and (d, d, d, d) arrays, or None
        None where no closed form is implemented (a 3D ellipsoid with three distinct axes).
    """
    d = check_dim(dim)
    a = _check_axes(d, semi_axes)
    m = np.zeros((d, d))
    if np.all(a == a[0]):
        W = np.eye(d) / d
        m[:] = 1.0 / (d * (d + 2))
        m[np.diag_indices(d)] = 3.0 / (d * (d + 2))
    elif d == 2:
        a1, a2 = a
        s = a1 + a2
        W = np.diag([a2 / s, a1 / s])
        m12 = a1 * a2 / (2 * s**2)
        m[:] = m12
        m[0, 0], m[1, 1] = W[0, 0] - m12, W[1, 1] - m12
    else:
        vals, counts = np.unique(a, return_counts=True)
        if len(vals) != 2:
            return None
        polar = int(np.flatnonzero(a == vals[counts == 1][0])[0])
        eq = [i for i in range(3) if i != polar]
        ae, c = a[eq[0]], a[polar]
        k = ae**2 / c**2 - 1.0
        I1, I2 = _spheroid_integrals(k)
        Wp = (ae / c) ** 2 * I1
        Mpppp = (ae / c) ** 4 * I2
        We = 0.5 * (1.0 - Wp)
        Mppee = 0.5 * (Wp - Mpppp)
        Meeee_plus = We - Mppee  # M_eeee + M_eeff, with M_eeee = 3 M_eeff
        W = np.zeros((3, 3))
        W[polar, polar], W[eq[0], eq[0]], W[eq[1], eq[1]] = Wp, We, We
        m[polar, polar] = Mpppp
        for e in eq:
            m[polar, e] = m[e, polar] = Mppee
            m[e, e] = 0.75 * Meeee_plus
        m[eq[0], eq[1]] = m[eq[1], eq[0]] = 0.25 * Meeee_plus
    return W, _fully_symmetric(m)


def _isotropic_P(d, coef, moments) -> NDArray[np.float64]:
    a, b, c = coef
    if b == 0 or a + b + c == 0:
        raise ParameterError(
            f"isotropic C with coefficients (a, b, c) = {coef} has a singular acoustic tensor"
            " (needs b != 0 and a + b + c != 0)"
        )
    W, M = moments
    P4 = np.einsum("qj,pi->pqij", np.eye(d), W) / b - (a + c) / (b * (a + b + c)) * M
    return as_matrix(P4)


def isotropic_hill_polarization(
    dim: int, bulk: float, shear: float, semi_axes: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Closed-form Hill polarisation of the standard isotropic medium (units 1/stiffness).

    Parameters
    ----------
    dim : int
        2 or 3.
    bulk, shear : float
        ``dim``-dimensional bulk and shear moduli of
        :func:`granmod.tensors.isotropic_stiffness` (2D: plane strain with
        ``nu = (K - G) / (2 K)``).
    semi_axes : array_like, optional
        Circle/sphere (default), ellipse, or spheroid (two equal semi-axes).

    Returns
    -------
    ndarray, shape (d², d²)
        ``P`` on the full non-symmetric strain space, antisymmetric block included.
    """
    d = check_dim(dim)
    moments = shape_moments(d, semi_axes)
    if moments is None:
        raise ParameterError(
            f"no closed form for the ellipsoid semi_axes={semi_axes!r}; use hill_polarization"
        )
    lam = bulk - 2.0 * shear / d
    return _isotropic_P(d, (lam, shear, shear), moments)


def isotropic_eshelby(
    dim: int, bulk: float, shear: float, semi_axes: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Closed-form Eshelby tensor ``E = P C`` of the standard isotropic medium (dimensionless).

    Parameters
    ----------
    dim : int
        2 or 3.
    bulk, shear : float
        ``dim``-dimensional bulk and shear moduli (units of stiffness). 2D elasticity with
        2D bulk ``K`` and shear ``G`` is plane strain with ``lambda = K - G``, ``mu = G``,
        ``nu = lambda / (2 (lambda + mu))``.
    semi_axes : array_like, optional
        Circle/sphere (default), ellipse, or spheroid (two equal semi-axes).

    Returns
    -------
    ndarray, shape (d², d²)
        ``E[p*d+q, r*d+s]``; the columns of antisymmetric eigenstrains are zero, the rows of
        the antisymmetric (rotational) interior strain are not.

    Examples
    --------
    >>> E = isotropic_eshelby(3, 5.0 / 3.0, 1.0)      # nu = 1/4
    >>> round(float(E[0, 0]), 12)                      # (7 - 5 nu) / (15 (1 - nu))
    0.511111111111
    """
    from .tensors import isotropic_stiffness

    P = isotropic_hill_polarization(dim, bulk, shear, semi_axes)
    return P @ isotropic_stiffness(dim, bulk, shear)


# --------------------------------------------------------------------------- public API
def hill_polarization(
    C: ArrayLike,
    semi_axes: ArrayLike | None = None,
    *,
    n_quad: int | None = None,
    return_error: bool = False,
    method: str = "auto",
    rtol: float = DEFAULT_RTOL,
):
    """Hill polarisation ``P`` of an ellipse/ellipsoid in a medium of stiffness ``C``.

    ``P_pqij = < xi_p [A(xi)^-1]_qj xi_i >`` over the unit circle/sphere ``zeta``,
    ``xi_i = zeta_i / a_i``, ``A_jl(xi) = C_ijkl xi_i xi_k`` (module docstring).

    Parameters
    ----------
    C : array_like, shape (d², d²) or (..., d², d²)
        Stiffness on the full non-symmetric strain space (index ``k*d+l``) with the major
        symmetry (asymmetry below ``1e-10 max|C|`` is taken as round-off and removed); may be
        singular on antisymmetric strains. Leading batch dimensions are allowed: a batch
        always goes through the quadrature, with one common order.
    semi_axes : array_like, optional
        Semi-axes along the coordinate axes (only ratios matter). Default circle/sphere.
    n_quad : int, optional
        Fixed order: 2D the number of trapezoid points on the circle; 3D the number of
        Gauss-Legendre nodes in ``cos(phi)`` (``2 n_quad`` trapezoid points in ``theta``).
        Default: adaptive, doubled from 64 (2D) / 16 (3D) until the error estimate is below
        ``rtol * max|P|`` or stops decreasing at the round-off floor.
    return_error : bool
        Also return the error estimate.
    method : {"auto", "quadrature", "closed"}
        ``"auto"`` uses the closed form when ``C`` is isotropic (relative tolerance 1e-12)
        and one exists for ``semi_axes``, and no ``n_quad`` is given; otherwise quadrature.
    rtol : float
        Target of the adaptive rule, relative to ``max|P|``.

    Returns
    -------
    P : ndarray, shape of ``C``
        Symmetric matrix, units 1/stiffness.
    error : float
        Only if ``return_error``: largest entry of ``|P_n - P_{n/2}|`` (units of P); for the
        closed form a round-off estimate ``16 eps max|P|``.

    Raises
    ------
    ParameterError
        Invalid ``C`` or ``semi_axes``, or a singular acoustic tensor.
    ConvergenceError
        The adaptive rule did not reach ``rtol`` at its largest order.

    Examples
    --------
    >>> from granmod.tensors import isotropic_stiffness
    >>> C = isotropic_stiffness(2, 2.0, 1.0)
    >>> P = hill_polarization(C, [2.0, 1.0], method="quadrature")
    >>> bool(np.allclose(P, hill_polarization(C, [2.0, 1.0]), atol=1e-14))
    True
    """
    P, err, _ = _hill(C, semi_axes, n_quad, method, rtol)
    return (P, err) if return_error else P


def _hill(C, semi_axes, n_quad, method, rtol):
    C, d = _check_C(C)
    a = _check_axes(d, semi_axes)
    if method not in ("auto", "quadrature", "closed"):
        raise ParameterError(f"method must be 'auto', 'quadrature' or 'closed', got {method!r}")
    if method != "quadrature" and (method == "closed" or n_quad is None):
        coef = isotropic_coefficients(C)
        moments = shape_moments(d, a) if coef is not None else None
        if moments is not None:
            P = _isotropic_P(d, coef, moments)
            return P, 16 * np.finfo(float).eps * float(np.max(np.abs(P))), None
        if method == "closed":
            raise ParameterError(
                "method='closed' needs an isotropic C and a circle, ellipse, sphere or"
                f" spheroid; got semi_axes={semi_axes!r}, isotropic={coef is not None}"
            )
    # not symmetrised: P == P.T holds to round-off by the index placement alone (tested)
    return _adaptive(C, d, a, n_quad, rtol)


def eshelby_tensor(
    C: ArrayLike,
    semi_axes: ArrayLike | None = None,
    *,
    n_quad: int | None = None,
    return_error: bool = False,
    method: str = "auto",
    rtol: float = DEFAULT_RTOL,
):
    """Eshelby tensor ``E = P C`` (dimensionless): interior strain ``Δε_pq = E_pqrs ε*_rs``.

    Parameters are those of :func:`hill_polarization`.

    Returns
    -------
    E : ndarray, shape of ``C``
        ``E[p*d+q, r*d+s]``, full non-symmetric strain space.
    error : float
        Only if ``return_error``: for quadrature the largest entry of
        ``|(P_n - P_{n/2}) C|``; for the closed form a round-off estimate.

    Examples
    --------
    >>> from granmod.tensors import isotropic_stiffness
    >>> C = isotropic_stiffness(2, 2.0, 1.0)                     # nu = 1/4
    >>> E = eshelby_tensor(C)
    >>> round(float(E[0, 3]), 12)                                # (4 nu - 1)/(8 (1 - nu))
    0.0
    """
    C_arr, d = _check_C(C)
    P, _, n = _hill(C_arr, semi_axes, n_quad, method, rtol)
    E = P @ C_arr
    if not return_error:
        return E
    if n is None:
        return E, 16 * np.finfo(float).eps * float(np.max(np.abs(E)))
    a = _check_axes(d, semi_axes)
    low = _quadrature(C_arr, d, a, max(n // 2, 1))
    return E, float(np.max(np.abs((P - low) @ C_arr)))
