r"""Analysis of the fields of a result dataset (any method: they share the variables).

* :func:`cell_histograms` -- frequency distributions of cell stress or strain components,
  in percent of the cells (the paper's Figs 4 and 5).
* :func:`directional_distribution` and :func:`fourier_coefficients` -- distributions of the
  normal and tangential contact relative displacements over the contact direction and their
  Fourier coefficients ``C, a2, b2, a4, b4`` of eqn 75 (Table 2), 2D.

Definition of the directional distribution (2D)
-----------------------------------------------
Contact ``c`` has the direction ``theta_c = atan2(n_y, n_x)`` of its normal ``n = l/|l|``
(from ``a`` to ``b``) and a value ``q_c``: the normal relative displacement ``delta . n``
(opening positive) or the magnitude ``|delta . t|`` of the tangential one (the paper's shear
distribution is of magnitudes: with uniform strain and an isotropic fabric it gives
``a4 = -2/3``, Table 2). Both are unchanged when the contact is oriented the other way, so
every contact is counted twice, at ``theta_c`` and ``theta_c + pi``, each with half its
weight: the distribution on ``[0, 2 pi)`` is ``pi``-periodic and has only even harmonics.

``weighting="density"`` (default): the contact values spread over the directions,

.. math::

    \delta(\theta) = \frac{1}{M} \sum_c q_c\,\tfrac12\,[\delta_D(\theta - \theta_c)
                     + \delta_D(\theta - \theta_c - \pi)],

so that ``C = \int_0^{2\pi} \delta\,d\theta`` is the mean of ``q`` over the contacts and the
fabric (how many contacts point in each direction) is part of the distribution, as in the
Rothenburg-Bathurst representations. Its Fourier coefficients by projection are exact sums,
no binning: ``C = (1/M) sum q_c``, ``a_k = 2 sum q_c cos(k theta_c) / sum q_c``,
``b_k = 2 sum q_c sin(k theta_c) / sum q_c`` (``method="projection"``), or a least-squares fit
of eqn 75 to the binned density (``method="lstsq"``; equal up to the binning error).

``weighting="average"``: ``delta(theta)`` is the mean of ``q`` over the contacts in the bin
around ``theta``, per radian (divided by ``2 pi``), so the fabric is removed and ``C`` is the
mean of ``q`` over the directions (equal to the density's ``C`` for an isotropic fabric); the
coefficients are a least-squares fit of eqn 75 to the non-empty bins.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError
from .packing import Packing
from .tensors import AXES

#: Fourier coefficient names of eqn 75.
FOURIER_NAMES = ("C", "a2", "b2", "a4", "b4")


def _default_components(variable: str, dim: int) -> tuple[str, ...]:
    shear = [AXES[i] + AXES[j] for i in range(dim) for j in range(i + 1, dim)][::-1]
    normal = [AXES[i] * 2 for i in range(dim)]
    if variable == "cell_strain":
        return (*normal, *("gamma_" + s for s in shear))
    return (*normal, *(s + "_sym" for s in shear))


def component(values: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    """A component of (..., d, d) tensors.

    ``"xy"`` (= ``t[0, 1]``), ``"xy_sym"`` (``(t_xy + t_yx)/2``) or ``"gamma_xy"``
    (``t_xy + t_yx``, engineering shear strain).
    """
    base = name.removeprefix("gamma_").removesuffix("_sym")
    if len(base) != 2 or any(c not in AXES[: values.shape[-1]] for c in base):
        raise ParameterError(f"unknown tensor component {name!r}")
    i, j = AXES.index(base[0]), AXES.index(base[1])
    if name.endswith("_sym"):
        return 0.5 * (values[..., i, j] + values[..., j, i])
    if name.startswith("gamma_"):
        return values[..., i, j] + values[..., j, i]
    return values[..., i, j]


def cell_histograms(
    ds: xr.Dataset,
    variable: Literal["cell_stress", "cell_strain"] = "cell_stress",
    *,
    load: str = "paper",
    components: tuple[str, ...] | None = None,
    bins: int | ArrayLike = 20,
    range: tuple[float, float] | None = None,
    weights: Literal["count", "volume"] = "count",
) -> xr.Dataset:
    """Frequency distribution of cell stress or strain components (Figs 4-5).

    Parameters
    ----------
    ds : xarray.Dataset
        A result dataset with the field ``variable`` (``load, particle, i, j``).
    variable : {"cell_stress", "cell_strain"}
    load : str
        Load case (default the paper's ``eps_yy = 1e-4``).
    components : tuple of str, optional
        Components (see :func:`component`); default normal components and the shear as
        ``"xy_sym"`` for stress, ``"gamma_xy"`` for strain (the paper's three in 2D).
    bins : int or array_like
        Number of bins (over ``range``, default each component's min..max) or shared
        edges, so that methods can be compared on the same bins.
    range : (float, float), optional
    weights : {"count", "volume"}
        Percent of the cells, or percent of the volume.

    Returns
    -------
    xarray.Dataset
        ``percent`` (component, bin), ``bin_edges`` (component, edge), ``bin_centre``
        (component, bin), ``mean`` and ``std`` (component), over the cells.
    """
    if variable not in ds:
        raise ParameterError(f"dataset has no {variable!r} (computed without fields?)")
    vals = ds[variable].sel(load=load).values
    d = vals.shape[-1]
    comps = components or _default_components(variable, d)
    if weights == "count":
        w = np.ones(vals.shape[0])
    elif weights == "volume":
        w = ds["cell_volume"].values
    else:
        raise ParameterError(f"weights must be 'count' or 'volume', got {weights!r}")
    w = 100.0 * w / w.sum()
    pct, edges, mean, std = [], [], [], []
    for name in comps:
        x = component(vals, name)
        h, e = np.histogram(x, bins=bins, range=range, weights=w)
        pct.append(h)
        edges.append(e)
        mean.append(np.average(x, weights=w))
        std.append(np.sqrt(np.average((x - mean[-1]) ** 2, weights=w)))
    edges_a = np.array(edges)
    out = xr.Dataset(
        {
            "percent": (("component", "bin"), np.array(pct), {"units": "%"}),
            "bin_edges": (("component", "edge"), edges_a),
            "bin_centre": (("component", "bin"), 0.5 * (edges_a[:, 1:] + edges_a[:, :-1])),
            "mean": (("component",), np.array(mean)),
            "std": (("component",), np.array(std)),
        },
        coords={"component": list(comps)},
        attrs={"variable": variable, "load": load, "weights": weights},
    )
    if "units" in ds[variable].attrs:
        for v in ("bin_edges", "bin_centre", "mean", "std"):
            out[v].attrs["units"] = ds[variable].attrs["units"]
    return out


def contact_angles(packing: Packing) -> NDArray[np.float64]:
    """(M,) direction ``atan2(n_y, n_x)`` of every contact normal, in ``[0, 2 pi)`` (2D)."""
    if packing.dim != 2:
        raise ParameterError("contact angles and eqn 75 are defined in 2D only")
    n = packing.normals
    return np.mod(np.arctan2(n[:, 1], n[:, 0]), 2 * np.pi)


def _contact_values(ds: xr.Dataset, quantity: str, load: str, absolute: bool | None):
    if quantity not in (
        "normal_displacement",
        "tangential_displacement",
        "normal_force",
        "tangential_force",
    ):
        raise ParameterError(f"unsupported contact quantity {quantity!r}")
    if quantity not in ds:
        raise ParameterError(f"dataset has no {quantity!r} (computed without fields?)")
    q = ds[quantity].sel(load=load).values
    if absolute is None:
        absolute = quantity.startswith("tangential")
    return np.abs(q) if absolute else q


def _basis(theta: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.stack(
        [
            np.ones_like(theta),
            np.cos(2 * theta),
            np.sin(2 * theta),
            np.cos(4 * theta),
            np.sin(4 * theta),
        ],
        axis=-1,
    )


def fourier_series(
    coefficients: Mapping[str, float] | Sequence[float] | NDArray[np.float64],
    theta: ArrayLike,
) -> NDArray[np.float64]:
    """Eqn 75 at the angles ``theta``: the one evaluation of the series in granmod.

    ``delta(theta) = C / (2 pi) (1 + a2 cos 2theta + b2 sin 2theta + a4 cos 4theta +
    b4 sin 4theta)``.

    Parameters
    ----------
    coefficients : mapping or sequence of float
        ``C, a2, b2, a4, b4``: a mapping with the keys of :data:`FOURIER_NAMES` (the output
        of :func:`fourier_coefficients`) or five numbers in that order. ``C`` carries the
        unit of the distributed quantity; the others are dimensionless.
    theta : array_like
        Angles (rad).

    Returns
    -------
    ndarray
        The series, shape of ``theta``, in the unit of ``C`` per radian.

    Examples
    --------
    >>> theta = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    >>> float(fourier_series([2.0, 0.5, 0.0, 0.1, 0.0], theta).mean() * 2 * np.pi)
    2.0
    """
    if isinstance(coefficients, Mapping):
        coef = np.array([coefficients[name] for name in FOURIER_NAMES], dtype=float)
    else:
        coef = np.asarray(coefficients, dtype=float)
    if coef.shape != (len(FOURIER_NAMES),):
        raise ParameterError(
            f"coefficients must be the {len(FOURIER_NAMES)} values {FOURIER_NAMES}, "
            f"got shape {coef.shape}"
        )
    ones = np.array([1.0, *coef[1:]])
    return coef[0] / (2 * np.pi) * (_basis(np.asarray(theta, dtype=float)) @ ones)


def _coefficients(beta: NDArray[np.float64]) -> dict[str, float]:
    c0 = beta[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = beta[1:] / c0
    return dict(zip(FOURIER_NAMES, [float(2 * np.pi * c0), *map(float, rel)], strict=True))


def _binned(theta: NDArray[np.float64], q: NDArray[np.float64], bins: int):
    """Both orientations of every contact (weight 1/2 each) in ``bins`` angle bins.

    Returns the bin centres (rad), the contact count per bin, the density
    ``sum q / (M width)`` and the bin mean over ``2 pi`` (NaN in empty bins).
    """
    th2 = np.concatenate([theta, np.mod(theta + np.pi, 2 * np.pi)])
    q2 = np.concatenate([q, q])
    edges = np.linspace(0.0, 2 * np.pi, bins + 1)
    width = edges[1] - edges[0]
    cnt, _ = np.histogram(th2, bins=edges, weights=np.full(th2.shape, 0.5))
    s, _ = np.histogram(th2, bins=edges, weights=0.5 * q2)
    full = cnt > 0
    average = np.where(full, s / np.where(full, cnt, 1), np.nan) / (2 * np.pi)
    return 0.5 * (edges[1:] + edges[:-1]), cnt, s / (len(q) * width), average


def directional_distribution(
    ds: xr.Dataset,
    packing: Packing,
    quantity: str = "normal_displacement",
    *,
    load: str = "paper",
    bins: int = 36,
    weighting: Literal["density", "average"] = "density",
    absolute: bool | None = None,
) -> xr.Dataset:
    """Distribution of a contact quantity over the contact direction (2D, module docstring).

    Parameters
    ----------
    ds : xarray.Dataset
        Result dataset with the contact fields.
    packing : Packing
        The packing of ``ds`` (contact normals).
    quantity : str
        ``"normal_displacement"`` (default), ``"tangential_displacement"`` or the forces.
    load : str
    bins : int
        Bins over ``[0, 2 pi)``.
    weighting : {"density", "average"}
    absolute : bool, optional
        Use ``|q|``; default True for tangential quantities, False for normal ones.

    Returns
    -------
    xarray.Dataset
        ``distribution`` (theta): density per radian, or bin mean per radian;
        ``fit`` (theta): eqn 75 with the coefficients of :func:`fourier_coefficients` (same
        ``weighting``), which are also stored as attributes; ``count`` (theta): contacts
        per bin (each counted twice, weight 1/2).
    """
    theta = contact_angles(packing)
    q = _contact_values(ds, quantity, load, absolute)
    if weighting not in ("density", "average"):
        raise ParameterError(f"weighting must be 'density' or 'average', got {weighting!r}")
    centres, cnt, density, average = _binned(theta, q, bins)
    dist = density if weighting == "density" else average
    coef = fourier_coefficients(
        ds, packing, quantity, load=load, weighting=weighting, bins=bins, absolute=absolute
    )
    fit = fourier_series(coef, centres)
    return xr.Dataset(
        {
            "distribution": ("theta", dist),
            "fit": ("theta", fit),
            "count": ("theta", cnt),
        },
        coords={"theta": ("theta", centres, {"units": "rad"})},
        attrs={"quantity": quantity, "load": load, "weighting": weighting, **coef},
    )


def fourier_coefficients(
    ds: xr.Dataset,
    packing: Packing,
    quantity: str = "normal_displacement",
    *,
    load: str = "paper",
    weighting: Literal["density", "average"] = "density",
    method: Literal["projection", "lstsq"] = "projection",
    bins: int = 36,
    absolute: bool | None = None,
) -> dict[str, float]:
    """Coefficients ``C, a2, b2, a4, b4`` of eqn 75 (2D, module docstring for definitions).

    ``delta(theta) = C/(2 pi) (1 + a2 cos 2theta + b2 sin 2theta + a4 cos 4theta +
    b4 sin 4theta)``. ``weighting="density"`` with ``method="projection"`` (default) is exact
    (no bins); ``method="lstsq"`` fits the binned distribution; ``weighting="average"`` is
    always a least-squares fit of the bin means.

    Notes
    -----
    Uniform strain on equal branches with an isotropic fabric would give ``a2 = -1`` for the
    normal displacement under ``eps_yy`` only and ``a4 = -2/3`` for the shear magnitude.
    """
    theta = contact_angles(packing)
    q = _contact_values(ds, quantity, load, absolute)
    if weighting == "density" and method == "projection":
        B = _basis(theta)  # both orientations give the same even harmonics
        beta = np.array([q.mean() / (2 * np.pi), *(2 * (q @ B[:, 1:]) / len(q) / (2 * np.pi))])
        return _coefficients(beta)
    if method not in ("projection", "lstsq"):
        raise ParameterError(f"method must be 'projection' or 'lstsq', got {method!r}")
    if weighting not in ("density", "average"):
        raise ParameterError(f"weighting must be 'density' or 'average', got {weighting!r}")
    centres, cnt, density, average = _binned(theta, q, bins)
    if weighting == "density":
        y, keep = density, np.ones(bins, bool)
    else:
        y, keep = average, cnt > 0
    beta = np.linalg.lstsq(_basis(centres[keep]), y[keep], rcond=None)[0]
    return _coefficients(beta)
