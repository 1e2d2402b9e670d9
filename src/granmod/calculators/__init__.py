"""The methods, chosen by name; every one returns the same result structure.

=============  =================================================================
``discrete``   exact static solve of the bonded contact network (eqns 8-11)
``uniform``    uniform strain: eqn 34 with the first term of eqn 28
``local``      local fluctuation: eqn 34 with the full eqn 28
``sc``         self-consistent: eqn 56 (Misra & Chang)
``cluster``    cluster estimate of order k: k contact hops relaxed exactly (beyond the paper)
``krylov``     block conjugate gradients from the affine field: an energy upper bound of
               ``discrete`` to a chosen accuracy (beyond the paper)
=============  =================================================================
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

import xarray as xr
from numpy.typing import ArrayLike

from ..errors import ParameterError
from ..laws import LinearContactLaw
from ..packing import Packing
from .base import Calculator

#: method name -> "module:class", imported on demand (a 2D uniform-strain run never
#: imports the sparse solver).
METHODS: dict[str, str] = {
    "discrete": "granmod.calculators.discrete:DiscreteCalculator",
    "uniform": "granmod.calculators.estimates:UniformStrainCalculator",
    "local": "granmod.calculators.estimates:LocalFluctuationCalculator",
    "sc": "granmod.calculators.selfconsistent:SelfConsistentCalculator",
    "cluster": "granmod.calculators.cluster:ClusterCalculator",
    "krylov": "granmod.calculators.krylov:KrylovCalculator",
}


def get_calculator(method: str, law: LinearContactLaw, **parameters: Any) -> Calculator:
    """The calculator of ``method`` with the contact ``law`` and method ``parameters``."""
    if method not in METHODS:
        raise ParameterError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    module, cls = METHODS[method].split(":")
    return getattr(import_module(module), cls)(law, **parameters)


def compute_moduli(
    packing: Packing,
    method: str = "discrete",
    *,
    kn: ArrayLike = 1.0,
    ks_kn: ArrayLike = 1.0,
    stiffness_unit: str = "N/m",
    fields: bool = True,
    **parameters: Any,
) -> xr.Dataset:
    """Effective stiffness (and fields) of ``packing`` by ``method``: one call, one dataset.

    Examples
    --------
    >>> from granmod.generate import preset
    >>> ds = compute_moduli(preset("A", seed=1), "uniform", kn=1750, ks_kn=0.1)
    >>> ds["stiffness_voigt"].shape
    (3, 3)
    """
    law = LinearContactLaw.from_ratio(kn, ks_kn, unit=stiffness_unit)
    return get_calculator(method, law, **parameters).compute(packing, fields=fields).result


__all__ = ["METHODS", "Calculator", "compute_moduli", "get_calculator"]
