"""The study grid: scenes (``defaults`` and ``vary`` expanded), solves, and their checks.

The vocabulary of a study (grid dimensions, method order, the reference method, the moduli
compared by ``M``) lives here too, so that every other part of :mod:`granmod.study` and the
figures read it from one place.
"""

from __future__ import annotations

import copy
import itertools
import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from ..errors import ParameterError
from .variants import METHOD_VARIANTS, base_method, method_options

GRID_DIMS = ("scene", "seed", "ks_kn", "method")
#: Method names, in the order of the paper's figures (the reference first).
METHOD_ORDER = ("discrete", "uniform", "local", "sc")
#: Reference method of the modulus ratio M.
REFERENCE = "discrete"
#: Moduli compared by M; the first is the paper's (Figs 2-3: the modulus under eps_yy).
MODULI = ("c2222", "bulk_modulus", "shear_modulus", "youngs_modulus")
PRIMARY_MODULUS = "c2222"
#: Coefficients of eqn 75 and the two relative-displacement components of Table 2.
FOURIER_COEFFICIENTS = ("C", "a2", "b2", "a4", "b4")
#: Packing parameters a study may vary (each combination is a scene).
VARY_KEYS = ("coordination", "void_ratio", "sizes", "n", "pressure")
#: Keys of a ``pressure:`` source (:func:`granmod.pressure.compress_to_pressure`; ``seed``
#: from the grid, the material from the scene's Hertz-Mindlin law where not given).
PRESSURE_KEYS = ("sizes", "pressure", "dim", "young", "poisson", "young_unit", "n")
#: Scene keys that may be set per study in ``defaults``.
SCENE_KEYS = ("packing", "law", "load", "methods", "options", "outputs")
#: Outputs that need the cell and contact fields.
FIELD_OUTPUTS = ("fields", "figures", "vtk")

#: Packing measures per (scene, seed): name -> (job attribute, long name, units).
PACKING_MEASURES: dict[str, tuple[str, str, str]] = {
    "n_particles": ("n_particles", "number of particles", "1"),
    "n_contacts": ("n_contacts", "number of bonded contacts", "1"),
    "void_ratio": ("packing_void_ratio", "void ratio e of the packing", "1"),
    "coordination": ("packing_coordination", "coordination number z = 2 M / N", "1"),
    "n_rattlers": ("packing_n_rattlers", "number of rattlers", "1"),
    "pressure": ("packing_pressure", "achieved pressure P of a pressure packing", "see attrs"),
    "coordination_without_rattlers": (
        "packing_coordination_without_rattlers",
        "coordination number without rattlers (pressure packing)",
        "1",
    ),
}

DEFAULT_SCENE: dict[str, Any] = {
    "law": {"kn": 1750.0, "stiffness_unit": "kN/m"},
    "load": "paper",
    "methods": list(METHOD_ORDER),
    "options": {},
    "outputs": {"moduli": True, "fields": False, "figures": True, "vtk": False},
}


#: Contact quantity of each relative-displacement component (granmod.analysis takes the
#: magnitude of the tangential one, as the paper does).
DISPLACEMENT_QUANTITIES = {
    "normal": "normal_displacement",
    "tangential": "tangential_displacement",
}


# --------------------------------------------------------------------------- the grid
@dataclass(frozen=True)
class SolveJob:
    """One solve of the study grid: a method on one packing at one Ks/Kn."""

    scene: str
    seed: int
    ks_kn: float
    method: str
    fields: bool


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge (``over`` wins); lists are replaced, not merged."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def format_value(value: Any) -> str:
    """A value as it appears in paths and scene names: floats round-trip (``repr``)."""
    if isinstance(value, float):
        return repr(value)
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", str(value)).strip("-")


def expand_scenes(study: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The scenes of a study, with the study ``defaults`` applied and ``vary`` expanded.

    Each base scene is crossed with every combination of the ``grid.vary`` packing
    parameters; a varied scene is named ``<scene>_<key><value>...`` and records the values
    in ``scene["vary"]``.

    Parameters
    ----------
    study : mapping
        One study of the configuration (``studies.<name>``).

    Returns
    -------
    dict
        Scene name -> scene (``packing``, ``law``, ``load``, ``methods``, ``options``,
        ``outputs``, ``vary``), in configuration order.
    """
    defaults = _merge(DEFAULT_SCENE, study.get("defaults", {}))
    vary = dict(study.get("grid", {}).get("vary", {}) or {})
    keys = [k for k in VARY_KEYS if k in vary] + sorted(set(vary) - set(VARY_KEYS))
    combos = list(itertools.product(*(vary[k] for k in keys))) if keys else [()]
    scenes: dict[str, dict[str, Any]] = {}
    for base_name, base in study["scenes"].items():
        scene = _merge(defaults, base)
        for combo in combos:
            values = dict(zip(keys, combo, strict=True))
            name = base_name + "".join(f"_{k}{format_value(v)}" for k, v in values.items())
            s = copy.deepcopy(scene)
            s["vary"] = values
            src = s["packing"]
            if "pressure" in values and "pressure" not in src:
                raise ParameterError(
                    f"scenes.{base_name}.packing: grid.vary pressure needs a pressure packing"
                )
            if values:
                if "preset" in src:
                    src["overrides"] = {**src.get("overrides", {}), **values}
                elif "generator" in src:
                    src["generator"] = {**src["generator"], **values}
                elif "pressure" in src:
                    src["pressure"] = {**src["pressure"], **values}
                else:
                    raise ParameterError(
                        f"scenes.{base_name}.packing: grid.vary {sorted(values)} needs a "
                        "preset, generator or pressure packing, not CSV files"
                    )
            if "pressure" in src:  # the grains' material: the scene's Hertz-Mindlin law's
                law = s.get("law", {})
                mat = {k: law[k] for k in ("young", "poisson", "young_unit") if k in law}
                src["pressure"] = {**mat, **src["pressure"]}
            scenes[name] = s
    return scenes


def needs_fields(scene: Mapping[str, Any]) -> bool:
    """Whether any requested output of ``scene`` needs the cell and contact fields."""
    outputs = scene.get("outputs", {})
    return any(bool(outputs.get(k, False)) for k in FIELD_OUTPUTS)


def ordered_methods(methods: Iterable[str]) -> list[str]:
    """Methods in the order of :data:`METHOD_ORDER`, each followed by its variants.

    Variants: :data:`METHOD_VARIANTS`; unknown names last, as given.

    Examples
    --------
    >>> ordered_methods(["sc", "discrete-displacement", "uniform", "discrete"])
    ['discrete', 'discrete-displacement', 'uniform', 'sc']
    """
    methods = [str(m) for m in dict.fromkeys(methods)]
    order = [
        name
        for base in METHOD_ORDER
        for name in (base, *(v for v, (b, _) in METHOD_VARIANTS.items() if b == base))
    ]
    known = [m for m in order if m in methods]
    return known + [m for m in methods if m not in order]


def study_methods() -> list[str]:
    """Every method name a study may run: the registered methods and their variants."""
    from ..calculators import METHODS

    return ordered_methods([*METHODS, *METHOD_VARIANTS])


def field_ks_kn(study: Mapping[str, Any]) -> float | None:
    """The Ks/Kn at which fields are computed (the figures' and VTK files' value)."""
    value = study.get("field_ks_kn")
    return None if value is None else float(value)


def scene_ks_kn(scene: Mapping[str, Any], grid_ks_kn: Iterable[float]) -> list[float]:
    """The Ks/Kn values a scene is solved at.

    The grid's, or for a Hertz-Mindlin scene its one ratio ``2 (1 - nu) / (2 - nu)`` (the
    grid's Ks/Kn does not apply to it).

    Examples
    --------
    >>> scene_ks_kn({"law": {"type": "hertz-mindlin", "young": 1.0, "poisson": 0.0}}, [0.1])
    [1.0]
    """
    law = law_parameters(scene.get("law", {}))
    if law:
        nu = law["poisson"]
        return [2.0 * (1.0 - nu) / (2.0 - nu)]
    return [float(v) for v in grid_ks_kn]


def solve_jobs(study: Mapping[str, Any]) -> list[SolveJob]:
    """Every solve of a study: scenes x seeds x Ks/Kn x the scene's methods.

    ``fields`` is set only where the scene asks for fields (figures, VTK or field output)
    and Ks/Kn is the study's ``field_ks_kn``: every other job computes moduli only. A
    Hertz-Mindlin scene is solved at its own Ks/Kn only (:func:`scene_ks_kn`).
    """
    grid = study["grid"]
    fks = field_ks_kn(study)
    jobs = []
    for name, scene in expand_scenes(study).items():
        for seed in grid["seeds"]:
            for ks in scene_ks_kn(scene, grid["ks_kn"]):
                ks = float(ks)
                f = needs_fields(scene) and fks is not None and ks == fks
                for m in ordered_methods(scene["methods"]):
                    jobs.append(SolveJob(name, int(seed), ks, m, bool(f)))
    return jobs


def check_study(name: str, study: Mapping[str, Any]) -> None:
    """Checks the schema cannot express; raises :class:`ParameterError` naming the key."""
    known = study_methods()
    where = f"studies.{name}"
    grid = study["grid"]
    for key in ("seeds", "ks_kn"):
        values = list(grid[key])
        if len(set(values)) != len(values):
            raise ParameterError(f"{where}.grid.{key}: repeated values in {values}")
    fks = field_ks_kn(study)
    if fks is not None and fks not in [float(v) for v in grid["ks_kn"]]:
        raise ParameterError(
            f"{where}.field_ks_kn: {fks!r} is not one of grid.ks_kn {list(grid['ks_kn'])}"
        )
    for scene_name, scene in expand_scenes(study).items():
        unknown = [m for m in scene["methods"] if m not in known]
        if unknown:
            raise ParameterError(
                f"{where}.scenes.{scene_name}.methods: unknown method(s) {unknown}; "
                f"known: {sorted(known)}"
            )
        extra = set(scene.get("options", {})) - set(scene["methods"])
        if extra:
            raise ParameterError(
                f"{where}.scenes.{scene_name}.options: options for method(s) {sorted(extra)} "
                f"that the scene does not run ({scene['methods']})"
            )
        check_packing_source(f"{where}.scenes.{scene_name}.packing", scene["packing"])
        try:
            law_parameters(scene.get("law", {}))
        except ParameterError as exc:
            raise ParameterError(f"{where}.scenes.{scene_name}.{exc}") from None
        _check_pressure_material(f"{where}.scenes.{scene_name}.packing", scene["packing"])
        kn = scene.get("law", {}).get("kn")
        if kn is not None and not (isinstance(kn, (int, float)) and math.isfinite(kn) and kn > 0):
            raise ParameterError(
                f"{where}.scenes.{scene_name}.law.kn: {kn!r} is not a positive finite stiffness"
            )
        for method, options in scene.get("options", {}).items():
            check_method_options(f"{where}.scenes.{scene_name}.options.{method}", method, options)
        if scene["outputs"].get("figures") and REFERENCE not in scene["methods"]:
            raise ParameterError(
                f"{where}.scenes.{scene_name}.outputs.figures: the figures compare every "
                f"method with {REFERENCE!r}, which is not in methods {scene['methods']}"
            )


def _check_pressure_material(where: str, source: Mapping[str, Any]) -> None:
    """A ``pressure:`` source has its sizes, pressure and the grains' material."""
    if "pressure" not in source:
        return
    missing = [k for k in ("sizes", "pressure", "young", "poisson") if k not in source["pressure"]]
    if missing:
        raise ParameterError(
            f"{where}.pressure: needs {missing} (young and poisson may come from the "
            "scene's law of type hertz-mindlin)"
        )


#: Keys of a ``generator:`` source and of a preset's ``overrides:``: the keyword arguments of
#: :func:`granmod.generate.generate_packing` (``seed`` comes from the grid) and ``n``.
GENERATOR_KEYS = ("sizes", "void_ratio", "coordination", "dim", "gap_tolerance", "n")


def _check_generator_values(where: str, params: Mapping[str, Any]) -> None:
    from .. import generate
    from ..errors import GenerationError

    unknown = sorted(set(params) - set(GENERATOR_KEYS))
    if unknown:
        raise ParameterError(
            f"{where}.{unknown[0]}: unknown key (accepted: {', '.join(GENERATOR_KEYS)})"
        )
    checks: dict[str, tuple[Callable[[Any], bool], str]] = {
        "void_ratio": (lambda v: _real(v) and 0 < v, "a positive finite number"),
        "coordination": (lambda v: _real(v) and 0 <= v, "a non-negative finite number"),
        "dim": (lambda v: v in (2, 3) and not isinstance(v, bool), "2 or 3"),
        "gap_tolerance": (lambda v: _real(v) and 0 <= v < 1, "a number in [0, 1)"),
        "n": (
            lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
            "an integer >= 1",
        ),
    }
    for key, (ok, accepted) in checks.items():
        if key in params and not ok(params[key]):
            raise ParameterError(f"{where}.{key}: {params[key]!r} is not {accepted}")
    if "sizes" in params:
        try:
            generate.parse_radii(str(params["sizes"]))
        except GenerationError as exc:
            raise ParameterError(f"{where}.sizes: {exc}") from None


def _real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_packing_source(where: str, source: Mapping[str, Any]) -> None:
    """Checks of a scene's ``packing`` source before any job runs (:class:`ParameterError`).

    The preset name, every key and value of ``overrides:`` and ``generator:`` (typos such
    as ``dmi`` are named), and the size specification, parsed by the library's
    :func:`granmod.generate.parse_radii`.
    """
    from .. import generate
    from ..errors import GenerationError

    if "preset" in source:
        name = str(source["preset"])
        if name.upper() not in generate.PRESETS:
            raise ParameterError(
                f"{where}.preset: {name!r} is not a preset (known: {sorted(generate.PRESETS)})"
            )
        _check_generator_values(f"{where}.overrides", dict(source.get("overrides") or {}))
    if "generator" in source:
        _check_generator_values(f"{where}.generator", dict(source["generator"]))
    if "pressure" in source:
        params = dict(source["pressure"])
        unknown = sorted(set(params) - set(PRESSURE_KEYS))
        if unknown:
            raise ParameterError(
                f"{where}.pressure: unknown key(s) {unknown}; accepted: {list(PRESSURE_KEYS)}"
            )
        p = params.get("pressure")
        if p is not None and not (_real(p) and p > 0):
            raise ParameterError(f"{where}.pressure.pressure: {p!r} is not a positive pressure")
        if isinstance(params.get("sizes"), str):
            try:
                generate.parse_radii(params["sizes"])
            except (GenerationError, ParameterError) as exc:
                raise ParameterError(f"{where}.pressure.sizes: {exc}") from None


def check_method_options(where: str, method: str, options: Mapping[str, Any]) -> None:
    """The options of ``method`` parsed against its declared types (:class:`ParameterError`).

    ``method`` may be a :data:`METHOD_VARIANTS` label: its own options are checked too.
    """
    from ..calculators import METHODS, get_calculator
    from ..laws import LinearContactLaw

    if base_method(method) not in METHODS:
        return  # reported with the scene's methods
    try:
        merged = method_options(method, options)
        get_calculator(base_method(method), LinearContactLaw.from_ratio(1.0, 1.0), **merged)
    except ParameterError as exc:
        raise ParameterError(f"{where}: {exc}") from None


def packing_source_files(source: Mapping[str, Any]) -> dict[str, str]:
    """The files a packing ``source`` reads (the inputs of its workflow rule).

    ``{"particles": ..., "contacts": ...}`` of a CSV source, empty for a preset or generator.
    """
    csv = source.get("csv")
    if not csv:
        return {}
    files = {"particles": str(csv["particles"])}
    if csv.get("contacts"):
        files["contacts"] = str(csv["contacts"])
    return files


def estimated_particles(source: Mapping[str, Any], default: int = 1000) -> int:
    """Number of particles of a packing source without building it (for job resources).

    Uses the library's presets and size parser (:func:`granmod.generate.parse_radii`); a CSV
    source counts the data lines of its particles file; ``default`` when unknown.
    """
    from .. import generate

    params: dict[str, Any] = {}
    if "preset" in source:
        params = dict(generate.PRESETS.get(str(source["preset"]).upper(), {}))
        params.update(source.get("overrides") or {})
    elif "generator" in source:
        params = dict(source["generator"])
    elif "pressure" in source:
        params = dict(source["pressure"])
    elif "csv" in source:
        try:
            with open(source["csv"]["particles"]) as f:
                return max(sum(1 for _ in f) - 1, 1)
        except OSError:
            return default
    if "n" in params:
        return int(params["n"])
    sizes = params.get("sizes")
    if isinstance(sizes, str):
        sizes = generate.parse_radii(sizes)
    return int(sizes.n) if sizes is not None and sizes.n else default


def law_parameters(law: Mapping[str, Any]) -> dict[str, Any]:
    """The :func:`~granmod.calculators.compute_moduli` keywords of a scene's ``law``.

    ``{}`` for the linear law (its ``kn`` and the grid's Ks/Kn are passed on their own);
    for ``type: hertz-mindlin``: ``law``, ``young``, ``poisson`` and ``stiffness_unit`` (the
    scene's ``young_unit``, default MPa).

    Examples
    --------
    >>> law_parameters({"type": "hertz-mindlin", "young": 70e3, "poisson": 0.2})
    {'law': 'hertz-mindlin', 'young': 70000.0, 'poisson': 0.2, 'stiffness_unit': 'MPa'}
    """
    kind = law.get("type", "linear")
    if kind == "linear":
        extra = sorted(set(law) & {"young", "poisson", "young_unit"})
        if extra:
            raise ParameterError(f"law: {extra} need type hertz-mindlin, got type {kind!r}")
        return {}
    if kind != "hertz-mindlin":
        raise ParameterError(f"law.type must be 'linear' or 'hertz-mindlin', got {kind!r}")
    missing = [k for k in ("young", "poisson") if k not in law]
    if missing:
        raise ParameterError(f"law: type hertz-mindlin needs {' and '.join(missing)}")
    return {
        "law": "hertz-mindlin",
        "young": float(law["young"]),
        "poisson": float(law["poisson"]),
        "stiffness_unit": str(law.get("young_unit", "MPa")),
    }
