"""Method variants of a study: a label standing for a registered method with fixed options.

Kept apart from :mod:`granmod.study.grid` so that a solve's code (:mod:`granmod.study.jobs`)
depends on this table only, not on the packing sources the grid checks.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..errors import ParameterError

#: Method variants a study may run besides the registered methods: label -> (registered
#: method, the options the label stands for). The study grid, the job files and the figures
#: carry the label; the solve runs the method with these options (over the scene's options
#: for the label). ``discrete-displacement`` is the discrete solve with the paper's own
#: boundary, eqn 10 (docs/theory.md §4.5); ``discrete-prestress``, ``uniform-prestress``,
#: ``sc-prestress`` and ``krylov-prestress`` add the geometric stiffness of the contact forces
#: (Hertz-Mindlin scenes, docs/theory.md §4.6), so that one packing is solved with and
#: without it.
METHOD_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "discrete-displacement": ("discrete", {"boundary": "displacement"}),
    "discrete-prestress": ("discrete", {"prestress": True}),
    "uniform-prestress": ("uniform", {"prestress": True}),
    "sc-prestress": ("sc", {"prestress": True}),
    "krylov-prestress": ("krylov", {"prestress": True}),
}
#: The second reference of M where a scene runs it: estimate / discrete with the paper's
#: displacement boundary (``modulus_ratio_displacement``, ``M_displacement``).
DISPLACEMENT_REFERENCE = "discrete-displacement"


def base_method(method: str) -> str:
    """The registered method (:data:`granmod.calculators.METHODS`) a study method runs.

    Examples
    --------
    >>> base_method("discrete-displacement"), base_method("sc")
    ('discrete', 'sc')
    """
    return METHOD_VARIANTS[method][0] if method in METHOD_VARIANTS else method


def method_options(method: str, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Calculator options of a study method: its variant's options, then the scene's.

    Parameters
    ----------
    method : str
        A registered method or a :data:`METHOD_VARIANTS` label.
    options : mapping, optional
        The scene's options for ``method`` (``options.<method>`` of the configuration).

    Raises
    ------
    ParameterError
        When ``options`` sets an option of the variant to another value (the label would
        no longer say what was computed).

    Examples
    --------
    >>> method_options("discrete-displacement", {"boundary_rotation": "affine"})
    {'boundary': 'displacement', 'boundary_rotation': 'affine'}
    """
    fixed = dict(METHOD_VARIANTS[method][1]) if method in METHOD_VARIANTS else {}
    options = dict(options or {})
    for key, value in fixed.items():
        if key in options and options[key] != value:
            raise ParameterError(
                f"{key}: {options[key]!r} contradicts the method "
                f"{method!r}, which is {base_method(method)!r} with {key}={value!r}"
            )
    return {**fixed, **options}
