"""Uniform-strain and local-fluctuation estimates (eqn 34 with eqn 28).

Both are volume averages of cell tensors (:mod:`granmod.cells`), ``C = (1/V) sum_n V^n C^n``,
and both impose the mean strain on every cell (``eps^n = eps``):

* ``uniform``: the first term of eqn 28 (every particle follows the mean strain); an upper
  bound of the discrete result.
* ``local``: eqn 28 in full, each particle relaxing its own translation with its neighbours
  held affine (``Gamma`` of eqn 18); ``relax_rotation=True`` relaxes its rotation as well
  (moment equilibrium, eqn 16).

Because ``V^n C^n`` does not depend on ``V^n`` (eqn 28 carries ``1/V^n``), the effective
tensor does not depend on the cell-volume choice; the cell stresses do.

Fields per load case: ``cell_strain`` (the applied strain), ``cell_stress`` (eqn 26),
``mean_stress`` (eqn 30), contact relative displacements (eqn 23, the mean of the two cell
estimates of each contact, oriented from ``a`` to ``b``: see
:func:`granmod.cells.contact_relative_displacements`), contact forces ``K delta`` and their
normal/tangential parts, the particle's own fluctuation ``displacement`` (``Gamma eps``; and
``rotation`` with ``relax_rotation``), ``cell_volume`` and ``cell_stiffness``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ..cells import (
    PINV_RTOL,
    CellTensors,
    cell_tensors,
    contact_relative_displacements,
    particle_fluctuations,
)
from ..errors import ParameterError
from ..network import contact_fields
from ..packing import Packing
from ..prestress import add_uniform_geometric_forces, pair_hessian, uniform_geometric_energy
from ..results import CalculationOutput
from .base import Calculator
from .options import CELL_OPTIONS, Option


def estimate_fields(
    packing: Packing,
    cells: CellTensors,
    strains: NDArray[np.float64],
    cell_strains: NDArray[np.float64] | None = None,
) -> dict[str, NDArray[np.float64]]:
    """Result fields of an estimate for (L, d, d) mean ``strains``.

    ``cell_strains`` (L, N, d, d) defaults to the mean strain in every cell. The cell stress
    is ``sigma^n = C^n eps^n`` (eqn 26, equal to eqn 27 with the cell's own contact
    estimates); the mean stress is its volume average (eqn 30).
    """
    d, n = packing.dim, packing.n_particles
    L = strains.shape[0]
    if cell_strains is None:
        cell_strains = np.broadcast_to(strains[:, None], (L, n, d, d))
    delta = contact_relative_displacements(packing, cells, cell_strains)
    u, rot = particle_fluctuations(cells, cell_strains)
    out = {
        **cells.cell_fields(cell_strains),
        "displacement": u,
        **contact_fields(packing.normals, cells.kn, cells.ks, delta),
    }
    if rot is not None:
        out["rotation"] = rot
    return out


def cell_diagnostics(cells: CellTensors) -> dict[str, Any]:
    """Diagnostics of the cell tensors: counts of singular and void cells."""
    return {"n_singular_cells": cells.n_singular, "n_void_cells": cells.n_void}


class _CellAverageCalculator(Calculator):
    """Eqn 34 over cell tensors with a given relaxation."""

    def _relax(self) -> str:  # pragma: no cover - overridden
        raise NotImplementedError

    def _check(self) -> None:
        cv = self.parameters["cell_volume"]
        if cv not in ("paper", "laguerre"):
            raise ParameterError(f"cell_volume must be 'paper' or 'laguerre', got {cv!r}")

    def cells(self, packing: Packing) -> CellTensors:
        """The cell tensors this method averages."""
        self._check()
        return cell_tensors(
            packing,
            self.law,
            relax=self._relax(),  # type: ignore[arg-type]
            cell_volume=self.parameters["cell_volume"],
            pinv_rtol=self.parameters.get("pinv_rtol", PINV_RTOL),
        )

    def calculate(
        self, packing: Packing, strains: NDArray[np.float64] | None
    ) -> CalculationOutput:
        cells = self.cells(packing)
        C = cells.effective_stiffness
        fields = {} if strains is None else estimate_fields(packing, cells, strains)
        return CalculationOutput(C, fields, cell_diagnostics(cells))


class UniformStrainCalculator(_CellAverageCalculator):
    """Uniform strain (Voigt): eqn 34 with the first term of eqn 28.

    Parameters
    ----------
    law : LinearContactLaw
    cell_volume : {"paper", "laguerre"}
        Cell volumes (the cell stresses depend on it, the effective tensor does not).
    prestress : bool
        Add the energy of the geometric stiffness ``-(f/|l|)(I - n n)`` of the contact forces
        the law records (law ``hertz-mindlin``) on the affine motion of the centres,
        ``(1/V) sum_c A_c^T G_c A_c`` on symmetric strains (default False). With ``Ks = 0``
        the result is the unrelaxed Hessian of the Hertz energy in the strain: the effective
        medium theory with its prestress term (docs/theory.md §4.6).

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> from granmod.laws import LinearContactLaw
    >>> calc = UniformStrainCalculator(LinearContactLaw(1.0, 0.0)).compute(hexagonal())
    >>> round(float(calc.result["bulk_modulus"]), 6)  # sqrt(3)/2 Kn
    0.866025
    """

    name: ClassVar[str] = "uniform"
    default_parameters: ClassVar[dict[str, Any]] = {"cell_volume": "paper", "prestress": False}
    option_specs: ClassVar[dict[str, Option]] = {
        "cell_volume": CELL_OPTIONS["cell_volume"],
        "prestress": Option.boolean(),
    }

    def _relax(self) -> str:
        return "none"

    def calculate(
        self, packing: Packing, strains: NDArray[np.float64] | None
    ) -> CalculationOutput:
        """The cell average, plus the geometric energy of the affine field with ``prestress``."""
        out = super().calculate(packing, strains)
        if not self.parameters["prestress"]:
            return out
        G = pair_hessian(packing.branch_vectors, 0.0, self.law.contact_forces(packing))
        energy = uniform_geometric_energy(packing.branch_vectors, G)
        stiffness = out.stiffness + energy / packing.volume
        fields = out.fields
        if strains is not None:
            add_uniform_geometric_forces(fields, packing, G, strains)
        return CalculationOutput(stiffness, fields, out.diagnostics)


class LocalFluctuationCalculator(_CellAverageCalculator):
    """Local fluctuation: eqn 34 with the full eqn 28 (each particle relaxes, neighbours affine).

    Parameters
    ----------
    law : LinearContactLaw
    relax_rotation : bool
        Relax each particle's rotation as well as its translation (eqns 15a and 16), not in
        the paper: shows how much of the remaining error comes from rotations.
    cell_volume : {"paper", "laguerre"}
    pinv_rtol : float
        Eigenvalue cut of the pseudo-inverse of ``sum_m K`` (:mod:`granmod.cells`).
    """

    name: ClassVar[str] = "local"
    default_parameters: ClassVar[dict[str, Any]] = {
        "relax_rotation": False,
        "cell_volume": "paper",
        "pinv_rtol": PINV_RTOL,
    }
    option_specs: ClassVar[dict[str, Option]] = dict(CELL_OPTIONS)

    def _relax(self) -> str:
        return "rotation" if self.parameters["relax_rotation"] else "translation"
