"""The calculator interface every method implements (ASE/freud style).

A calculator holds its parameters (the contact law and method options); ``compute(packing)``
does the work and returns ``self``; the result dataset is ``calc.result``. A calculator
recomputes only when something its result depends on changed: the cache is keyed on the
content of the packing, the law, the parameters and the request (:func:`state_key`), never on
object identities, which Python recycles.
"""

from __future__ import annotations

import hashlib
import json
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from ..errors import GranmodError, PackingError, ParameterError, SolverError
from ..laws import LinearContactLaw
from ..packing import Packing
from ..results import CalculationOutput, build_result, load_cases
from .options import Option, parse_options


def secant_start(solved: Sequence[tuple[float, Any]], at: float, *, log: bool = False) -> Any:
    """A starting value at the parameter ``at`` from the ``(parameter, value)`` solved so far.

    The last value, extrapolated along the secant of the last two, linear in the parameter
    or (``log``) in its logarithm; None when nothing is solved, and the last value alone
    where the secant is not defined (equal parameters, a parameter not positive for
    ``log``, values of different shapes). The warm starts of the self-consistent iteration
    (:func:`granmod.study.jobs.warm_start`) and of krylov sweeps
    (:func:`granmod.calculators.krylov.sweep_krylov`).

    Examples
    --------
    >>> import numpy as np
    >>> secant_start([(0.1, np.eye(2)), (0.2, 2 * np.eye(2))], 0.4)
    array([[4., 0.],
           [0., 4.]])
    >>> secant_start([(0.01, np.ones(2)), (0.1, 2 * np.ones(2))], 1.0, log=True)
    array([3., 3.])
    """
    if not solved:
        return None
    k1, v1 = solved[-1]
    if len(solved) == 1:
        return v1
    k0, v0 = solved[-2]
    if k0 == k1 or np.shape(v0) != np.shape(v1) or (log and min(k0, k1, at) <= 0):
        return v1
    if log:
        f = (np.log(at) - np.log(k1)) / (np.log(k1) - np.log(k0))
    else:
        f = (at - k1) / (k1 - k0)
    return v1 + f * (v1 - v0)


def _update_array(h: Any, arr: Any) -> None:
    a = np.ascontiguousarray(np.asarray(arr))
    h.update(f"{a.dtype.str}{a.shape};".encode())
    h.update(a.tobytes())


def state_key(
    packing: Packing,
    law: LinearContactLaw,
    parameters: dict[str, Any],
    properties: tuple[str, ...],
    loads: tuple[list[str], NDArray[np.float64]] | None,
) -> str:
    """A hash of everything a result depends on, by content.

    Parameters
    ----------
    packing : Packing
        Its :meth:`~granmod.Packing.fingerprint` (positions, radii, cell, contacts, shifts,
        gap tolerance, length unit, attrs).
    law : LinearContactLaw
        ``kn``, ``ks`` (scalar or per contact), ``force`` (if recorded) and ``unit``.
    parameters : dict
        The method options.
    properties : tuple of str
        The properties asked for (``"stiffness"``, ``"fields"``).
    loads : (names, (L, d, d) strains), optional
        The load cases of the fields; ignored when the fields are not asked for.

    Returns
    -------
    str
        Hexadecimal BLAKE2b digest.
    """
    h = hashlib.blake2b(digest_size=16)
    h.update(packing.fingerprint().encode())
    _update_array(h, law.kn)
    _update_array(h, law.ks)
    if law.force is not None:
        _update_array(h, law.force)
    meta: list[Any] = [law.unit, sorted(properties), parameters]
    if "fields" in properties and loads is not None:
        meta.append(list(loads[0]))
        _update_array(h, np.asarray(loads[1], dtype=float))
    h.update(json.dumps(meta, sort_keys=True, default=repr).encode())
    return h.hexdigest()


#: Ks/Kn below which a tangential spring is lost in the round-off of Kn (a solver failure
#: there is reported as such, with the way out: Ks/Kn = 0).
TINY_KS_KN = 1e-12


class Calculator(ABC):
    """Base class of the methods.

    Parameters
    ----------
    law : LinearContactLaw
        Contact stiffnesses.
    **parameters
        Method options; the accepted names and defaults are ``default_parameters``.

    Subclasses set ``name``, ``default_parameters`` with the declared type and range of
    every option in ``option_specs`` (:mod:`granmod.calculators.options`),
    ``implemented_properties``, and implement :meth:`calculate`.
    """

    name: ClassVar[str] = ""
    #: What :meth:`calculate` computes: ``"stiffness"`` always, ``"fields"`` (per-particle
    #: and per-contact fields of the load cases) where the method has them. :meth:`compute`
    #: refuses a request for anything else.
    implemented_properties: ClassVar[tuple[str, ...]] = ("stiffness", "fields")
    default_parameters: ClassVar[dict[str, Any]] = {}
    #: Option name -> its declared type and range; every option given is parsed against it
    #: (a command-line text such as ``"off"`` or ``"1e-8"`` as well as a Python value).
    option_specs: ClassVar[dict[str, Option]] = {}

    def __init__(self, law: LinearContactLaw, **parameters: Any) -> None:
        unknown = set(parameters) - set(self.default_parameters)
        if unknown:
            raise ParameterError(
                f"unknown parameter(s) {sorted(unknown)} for method {self.name!r}; "
                f"accepted: {sorted(self.default_parameters)}"
            )
        undeclared = sorted(set(parameters) - set(self.option_specs))
        if undeclared:
            raise ParameterError(
                f"option(s) {undeclared} of method {self.name!r} have no declared type in "
                f"{type(self).__name__}.option_specs, so their values cannot be checked"
            )
        self.law = law
        self.parameters: dict[str, Any] = {
            **self.default_parameters,
            **parse_options(self.name, self.option_specs, parameters),
        }
        self._result: xr.Dataset | None = None
        self._state: str | None = None

    @abstractmethod
    def calculate(
        self, packing: Packing, strains: NDArray[np.float64] | None
    ) -> CalculationOutput:
        """Compute the stiffness, and the fields for the (L, d, d) mean ``strains`` if given."""

    def compute(
        self,
        packing: Packing,
        *,
        fields: bool = True,
        loads: tuple[list[str], NDArray[np.float64]] | None = None,
    ) -> Calculator:
        """Run the method on ``packing``; fields for ``loads`` (default: standard cases).

        Returns ``self``; the dataset is :attr:`result`. The last result is reused when the
        packing, the law, the parameters and the request are equal in content to those it
        was computed from (:func:`state_key`); a change made in place is seen.
        """
        properties = ("stiffness", "fields") if fields else ("stiffness",)
        missing = [p for p in properties if p not in self.implemented_properties]
        if missing:
            raise ParameterError(
                f"method {self.name!r} does not compute {missing} "
                f"(implemented: {list(self.implemented_properties)})"
            )
        state = state_key(packing, self.law, self.parameters, properties, loads)
        if self._result is not None and state == self._state:
            return self
        if packing.n_contacts == 0:
            raise PackingError(
                f"contacts: the packing of {packing.n_particles} particle(s) has no contacts, "
                f"so its stiffness is not defined (method {self.name!r})"
            )
        names, strains = (loads or load_cases(packing.dim)) if fields else (None, None)
        t0 = time.perf_counter()
        try:
            out = self.calculate(packing, strains)
        except SolverError as exc:
            ratio = self.law.ks_kn[self.law.ks > 0]
            if ratio.size and float(ratio.min()) < TINY_KS_KN:
                raise SolverError(
                    f"method {self.name!r}: the linear system is singular to round-off at "
                    f"Ks/Kn = {float(ratio.min()):.3g} (below {TINY_KS_KN:g} the tangential "
                    "springs vanish next to Kn); use Ks/Kn = 0 for frictionless contacts, or "
                    f"a ratio >= {TINY_KS_KN:g} ({exc})"
                ) from None
            raise
        out.diagnostics.setdefault("wall_time", time.perf_counter() - t0)
        out.diagnostics.setdefault("outside_physical_range", self.law.outside_physical_range)
        if strains is not None:
            out.fields.setdefault("applied_strain", strains)
        self._result = build_result(
            out, packing, self.law, self.name, names, parameters=self.parameters
        )
        self._state = state
        return self

    @property
    def result(self) -> xr.Dataset:
        """The result dataset of the last :meth:`compute`."""
        if self._result is None:
            raise GranmodError(f"{type(self).__name__}.compute() has not been called")
        return self._result

    @property
    def stiffness(self) -> NDArray[np.float64]:
        """Effective stiffness on the non-symmetric strain space (d² x d²)."""
        return self.result["stiffness"].values

    @property
    def stiffness_voigt(self) -> NDArray[np.float64]:
        """Effective stiffness in Voigt form."""
        return self.result["stiffness_voigt"].values
