"""Geometric (prestress) stiffness of compressed contacts: the pair Hessian.

A central pair energy ``V(r)`` of the centre distance ``r = |l|`` has the Hessian, with
respect to the relative centre position ``l = x_b - x_a``,

``d^2 V / dl dl = V''(r) n n + (V'(r) / r) (I - n n)``,  ``n = l / r``.

For a compressive contact force ``f = -V'(r) > 0`` (the Hertz force ``F`` of
:func:`granmod.laws.hertz_normal_force`) the first term is the normal tangent stiffness
``Kn = V''`` and the second the softening ``-(f / r)(I - n n)``: a compressed pair loses
transverse stiffness in proportion to its force over its length. :func:`pair_hessian` gives
these blocks; they act on the relative displacement of the *centres* (``u_b - u_a`` plus
the affine part), not on the contact-point displacement that carries ``Ks`` and the
rotations. The discrete method adds them with ``prestress=true``
(:func:`granmod.calculators.discrete.add_prestress`; docs/theory.md §4.6).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["pair_hessian"]


def pair_hessian(branch: ArrayLike, kn: ArrayLike, force: ArrayLike) -> NDArray[np.float64]:
    """(M, d, d) pair Hessians ``Kn n n - (f / |l|)(I - n n)`` of central compressed pairs.

    Parameters
    ----------
    branch : (M, d) array_like
        Branch vectors ``l`` (length unit).
    kn : float or (M,) array_like
        Normal tangent stiffness ``V''(|l|)`` (force / length).
    force : float or (M,) array_like
        Compressive pair force ``f = -V'(|l|)`` (> 0 in compression; force).

    Examples
    --------
    >>> pair_hessian([[2.0, 0.0]], 3.0, 1.0)[0].tolist()
    [[3.0, 0.0], [0.0, -0.5]]
    """
    l_ = np.asarray(branch, dtype=float)
    r = np.linalg.norm(l_, axis=1)
    n = l_ / r[:, None]
    m = l_.shape[0]
    kn = np.broadcast_to(np.asarray(kn, dtype=float), (m,))
    f = np.broadcast_to(np.asarray(force, dtype=float), (m,))
    nn = n[:, :, None] * n[:, None, :]
    eye = np.eye(l_.shape[1])[None]
    return kn[:, None, None] * nn - (f / r)[:, None, None] * (eye - nn)
