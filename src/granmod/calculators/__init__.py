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
from ..laws import HertzMindlinLaw, LinearContactLaw, law_from_attrs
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


# PLR0913: waived: the law and its options as keywords of one call
def compute_moduli(  # noqa: PLR0913
    packing: Packing,
    method: str = "discrete",
    *,
    kn: ArrayLike = 1.0,
    ks_kn: ArrayLike = 1.0,
    stiffness_unit: str | None = None,
    fields: bool = True,
    law: str = "linear",
    young: float | None = None,
    poisson: float | None = None,
    **parameters: Any,
) -> xr.Dataset:
    """Effective stiffness (and fields) of ``packing`` by ``method``: one call, one dataset.

    Parameters
    ----------
    packing : Packing
        The packing.
    method : str
        One of :data:`METHODS`.
    kn, ks_kn : float or (M,) array_like
        The linear law (``law="linear"``, the paper's; the default).
    stiffness_unit : str, optional
        Unit of ``kn`` (linear law, default ``"N/m"``) or of ``young`` (Hertz-Mindlin,
        default the packing's record, else ``"MPa"``).
    fields : bool
        Per-contact and per-particle fields as well as the stiffness.
    law : {"linear", "hertz-mindlin"}
        ``"hertz-mindlin"``: per-contact ``Kn, Ks`` from the overlaps and the grains'
        ``young`` and ``poisson`` (:class:`granmod.laws.HertzMindlinLaw`; non-overlapping
        contacts are dropped). Without ``young`` and ``poisson`` they are read from the
        packing's attrs (written by ``granmod pack --pressure``), and so is the unit.
    young, poisson : float, optional
        Young's modulus and Poisson's ratio of the grains (Hertz-Mindlin only).
    **parameters
        Method options.

    Examples
    --------
    >>> from granmod.generate import preset
    >>> ds = compute_moduli(preset("A", seed=1), "uniform", kn=1750, ks_kn=0.1)
    >>> ds["stiffness_voigt"].shape
    (3, 3)
    """
    if law == "linear":
        if young is not None or poisson is not None:
            raise ParameterError("young and poisson are for law 'hertz-mindlin', not 'linear'")
        linear = LinearContactLaw.from_ratio(kn, ks_kn, unit=stiffness_unit or "N/m")
        return get_calculator(method, linear, **parameters).compute(packing, fields=fields).result
    if law != "hertz-mindlin":
        raise ParameterError(f"law must be 'linear' or 'hertz-mindlin', got {law!r}")
    hertz = hertz_law_for(packing, young, poisson, stiffness_unit)
    contacts, linear = hertz.apply(packing)
    ds = get_calculator(method, linear, **parameters).compute(contacts, fields=fields).result
    ds.attrs.update(hertz.as_attrs())
    ds.attrs["hertz_removed_contacts"] = packing.n_contacts - contacts.n_contacts
    ds.attrs["hertz_mean_stress"] = hertz.mean_stress(contacts)
    if fields:
        unit = linear.unit
        ds["contact_kn"] = ("contact", linear.kn, {"long_name": "Hertz-Mindlin Kn", "units": unit})
        ds["contact_ks"] = ("contact", linear.ks, {"long_name": "Mindlin Ks", "units": unit})
        ds["overlap"] = (
            "contact",
            hertz.overlaps(contacts),
            {"long_name": "overlap R_a + R_b - |l|", "units": contacts.length_unit},
        )
    return ds


def hertz_law_for(
    packing: Packing, young: float | None, poisson: float | None, unit: str | None = None
) -> HertzMindlinLaw:
    """The Hertz-Mindlin law of ``young``/``poisson``, or the one ``packing.attrs`` records."""
    stored = law_from_attrs(packing.attrs)
    if young is None and poisson is None:
        if stored is None:
            raise ParameterError(
                "law 'hertz-mindlin' needs young and poisson (the packing records no "
                "contact_law 'hertz-mindlin' in its attrs)"
            )
        return stored
    if young is None or poisson is None:
        if stored is None:
            missing = "young" if young is None else "poisson"
            raise ParameterError(f"law 'hertz-mindlin' needs {missing} as well")
        young = stored.young if young is None else young
        poisson = stored.poisson if poisson is None else poisson
    if unit is None:
        unit = stored.unit if stored is not None else "MPa"
    return HertzMindlinLaw(young, poisson, unit=unit)


__all__ = ["METHODS", "Calculator", "compute_moduli", "get_calculator", "hertz_law_for"]
