"""Packing sources of a scene: a preset, generator parameters, a pressure or CSV files.

:func:`make_packing` builds the packing of one (scene, seed); :func:`estimated_n` gives its
number of particles without building it (the workflow scales resources with it).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..packing import Packing


def make_packing(source: Mapping[str, Any], seed: int) -> Packing:
    """The packing of a scene's ``packing`` source for one ``seed``.

    Parameters
    ----------
    source : mapping
        One of ``{"preset": name, "overrides": {...}}``,
        ``{"generator": {"sizes": spec, "void_ratio": e, "coordination": z, "dim": d, ...}}``
        ``{"pressure": {"sizes": spec, "pressure": P, "young": E, "poisson": nu, "dim": d}}``
        (:func:`granmod.pressure.compress_to_pressure`)
        or ``{"csv": {"particles": path, "contacts": path, "cell": [...], ...}}``. A size
        ``spec`` is a string of :func:`granmod.generate.parse_radii`; ``n`` (the ``vary``
        key for N) resizes the size distribution to ``n`` particles, keeping its shape
        (the proportions of a discrete mixture).
    seed : int
        Random seed of the generator (CSV packings ignore it).
    """
    if "preset" in source or "generator" in source:
        from .. import generate

        if "preset" in source:
            name = str(source["preset"])
            params = dict(source.get("overrides", {}))
            base = generate.PRESETS.get(name.upper(), {}).get("sizes")
        else:
            name = None
            params = dict(source["generator"])
            base = None
        if isinstance(params.get("sizes"), str):
            params["sizes"] = generate.parse_radii(params["sizes"])
        n = params.pop("n", None)
        if n is not None:
            params["sizes"] = resize_distribution(params.get("sizes", base), int(n))
        if name is not None:
            return generate.preset(name, seed=int(seed), **params)
        sizes = params.pop("sizes")
        return generate.generate_packing(sizes, seed=int(seed), **params)
    if "pressure" in source:
        from .. import generate
        from ..pressure import compress_to_pressure

        params = dict(source["pressure"])
        sizes = params.pop("sizes")
        if isinstance(sizes, str):
            sizes = generate.parse_radii(sizes)
        n = params.pop("n", None)
        if n is not None:
            sizes = resize_distribution(sizes, int(n))
        return compress_to_pressure(sizes, seed=int(seed), **params)
    if "csv" in source:
        from ..io import read_csv_packing

        params = dict(source["csv"])
        return read_csv_packing(params.pop("particles"), params.pop("contacts", None), **params)
    raise ParameterError(
        f"packing: needs one of preset, generator, pressure, csv; got {sorted(source)}"
    )


def resize_distribution(sizes: Any, n: int) -> Any:
    """The size distribution ``sizes`` with ``n`` particles, same shape.

    A discrete mixture keeps its radii and the proportions of its counts (largest
    remainders, so the counts sum to ``n``); uniform and lognormal keep their parameters.
    """
    from ..generate import SizeDistribution

    if sizes is None:
        raise ParameterError("n: a size distribution to resize is needed (sizes or a preset)")
    if n < 1:
        raise ParameterError(f"n must be a positive number of particles, got {n}")
    spec = sizes.as_dict()
    kind = spec["kind"]
    if kind == "uniform":
        return SizeDistribution.uniform(spec["low"], spec["high"], n)
    if kind == "lognormal":
        return SizeDistribution.lognormal(spec["median"], spec["sigma"], n)
    counts = np.asarray(spec["counts"], float)
    exact = counts / counts.sum() * n
    new = np.floor(exact).astype(int)
    order = np.argsort(-(exact - new), kind="stable")
    new[order[: n - int(new.sum())]] += 1
    return SizeDistribution.discrete(dict(zip(spec["radii"], new.tolist(), strict=True)))


def estimated_n(source: Mapping[str, Any]) -> int:
    """Number of particles of a packing source, without building the packing.

    The preset's size distribution (:data:`granmod.generate.PRESETS`) or the generator's
    ``sizes`` (a :func:`granmod.generate.parse_radii` specification), resized by ``n``
    where given; a CSV packing counts the rows of its particle file (its header excluded).

    Examples
    --------
    >>> estimated_n({"preset": "A"}), estimated_n({"generator": {"sizes": "0.1:50,0.2:50"}})
    (144, 100)
    >>> estimated_n({"preset": "B", "overrides": {"n": 1000}})
    1000
    """
    if "preset" in source or "generator" in source or "pressure" in source:
        from .. import generate

        params = dict(source.get("overrides", {})) if "preset" in source else {}
        params.update(source.get("generator", {}))
        params.update(source.get("pressure", {}))
        if "n" in params:
            return int(params["n"])
        sizes = params.get("sizes")
        if sizes is None and "preset" in source:
            name = str(source["preset"]).upper()
            if name not in generate.PRESETS:
                raise ParameterError(
                    f"packing.preset: must be one of {sorted(generate.PRESETS)}, got "
                    f"{source['preset']!r}"
                )
            sizes = generate.PRESETS[name]["sizes"]
        if isinstance(sizes, str):
            sizes = generate.parse_radii(sizes)
        if sizes is None:
            raise ParameterError("packing.generator: needs sizes (or n with a preset)")
        return int(sizes.n)
    if "csv" in source:
        path = Path(source["csv"]["particles"])
        try:
            with path.open() as f:
                return max(sum(1 for _ in f) - 1, 1)
        except OSError as exc:
            raise ParameterError(
                f"packing.csv.particles: cannot read {str(path)!r}: {exc}"
            ) from None
    raise ParameterError(
        f"packing: needs one of preset, generator, pressure, csv; got {sorted(source)}"
    )
