"""The calculator interface every method implements (ASE/freud style).

A calculator holds its parameters (the contact law and method options); ``compute(packing)``
does the work and returns ``self``; the result dataset is ``calc.result``. A calculator
recomputes only when the packing or the request changed.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from ..errors import GranmodError, PackingError, ParameterError
from ..laws import LinearContactLaw
from ..packing import Packing
from ..results import CalculationOutput, build_result, load_cases


class Calculator(ABC):
    """Base class of the methods.

    Parameters
    ----------
    law : LinearContactLaw
        Contact stiffnesses.
    **parameters
        Method options; the accepted names and defaults are ``default_parameters``.

    Subclasses set ``name``, ``default_parameters`` and implement :meth:`calculate`.
    """

    name: ClassVar[str] = ""
    implemented_properties: ClassVar[tuple[str, ...]] = ("stiffness", "fields")
    default_parameters: ClassVar[dict[str, Any]] = {}

    def __init__(self, law: LinearContactLaw, **parameters: Any) -> None:
        unknown = set(parameters) - set(self.default_parameters)
        if unknown:
            raise ParameterError(
                f"unknown parameter(s) {sorted(unknown)} for method {self.name!r}; "
                f"accepted: {sorted(self.default_parameters)}"
            )
        self.law = law
        self.parameters: dict[str, Any] = {**self.default_parameters, **parameters}
        self._result: xr.Dataset | None = None
        self._state: tuple[Any, ...] | None = None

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

        Returns ``self``; the dataset is :attr:`result`.
        """
        state = (id(packing), fields, None if loads is None else id(loads))
        if self._result is not None and state == self._state:
            return self
        if packing.n_contacts == 0:
            raise PackingError(
                f"contacts: the packing of {packing.n_particles} particle(s) has no contacts, "
                f"so its stiffness is not defined (method {self.name!r})"
            )
        names, strains = (loads or load_cases(packing.dim)) if fields else (None, None)
        t0 = time.perf_counter()
        out = self.calculate(packing, strains)
        out.diagnostics.setdefault("wall_time", time.perf_counter() - t0)
        out.diagnostics.setdefault("outside_physical_range", self.law.outside_physical_range)
        if fields:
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
