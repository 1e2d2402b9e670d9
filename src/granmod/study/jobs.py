"""The solves of a study: one method on one packing, and a packing's whole batch.

:func:`run_job` is one solve. :func:`run_batch` is every solve one packing's scene asks for,
in one process: the discrete solves share one symbolic analysis of the factorisation across
Ks/Kn (:func:`granmod.calculators.discrete.sweep_stiffness`), the self-consistent iteration
starts from the solutions at the neighbouring Ks/Kn (reused ones included, so that a batch
restarted after an interruption gives the results of an uninterrupted one to the bit), and
a method that does not factorise (uniform strain, local fluctuation) never imports the
sparse solver. Each solve is written
to its own job file tagged with the key of what it depends on (:func:`solve_key`); a batch
reuses every job file whose key matches, so a new Ks/Kn value computes only that value and
a batch restarted after an interruption computes only what is missing.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np
import xarray as xr

from ..errors import GranmodError, ParameterError
from ..packing import Packing
from .variants import base_method, method_options

#: Attribute of a job file holding its :func:`solve_key`.
KEY_ATTR = "granmod_key"


def job_attrs(
    packing: Packing, *, scene: str, seed: int, ks_kn: float, kn: float, fields: bool
) -> dict[str, Any]:
    """The grid keys and packing measures a job dataset carries for the study dataset.

    A packing made at a pressure (:func:`granmod.pressure.compress_to_pressure`) adds its
    achieved ``packing_pressure`` and ``packing_coordination_without_rattlers``.
    """
    extra = {
        f"packing_{k}": float(packing.attrs[k])
        for k in ("pressure", "coordination_without_rattlers")
        if k in packing.attrs
    }
    return extra | {
        "scene": scene,
        "seed": int(seed),
        "ks_kn": float(ks_kn),
        "kn": float(kn),
        "packing_void_ratio": float(packing.void_ratio),
        "packing_coordination": float(packing.coordination),
        "packing_n_rattlers": int(packing.n_rattlers),
        "has_fields": int(bool(fields)),
    }


# PLR0913: waived: the job's inputs as keywords
def run_job(  # noqa: PLR0913
    packing: Packing,
    *,
    scene: str,
    seed: int,
    ks_kn: float,
    method: str,
    kn: float,
    stiffness_unit: str,
    fields: bool,
    options: Mapping[str, Any] | None = None,
    law: Mapping[str, Any] | None = None,
) -> xr.Dataset:
    """One solve of the grid: :func:`granmod.calculators.compute_moduli` plus its grid keys.

    The dataset is the method's result with attributes ``scene``, ``seed``, ``ks_kn`` and
    the packing measures (``void_ratio``, ``coordination``, ``n_rattlers``) that the study
    dataset collects. ``law`` (from :func:`granmod.study.grid.law_parameters`) selects the
    Hertz-Mindlin law: then ``kn``, ``ks_kn`` and ``stiffness_unit`` do not apply.
    ``method`` may be a variant label (:data:`granmod.study.grid.METHOD_VARIANTS`): the
    registered method runs with the variant's options, and the dataset's ``method``
    attribute is the label (:func:`label_result`).
    """
    from ..calculators import compute_moduli

    law_kw = dict(law or {})
    if law_kw.get("law", "linear") == "linear":
        law_kw = {"kn": kn, "ks_kn": ks_kn, "stiffness_unit": stiffness_unit}
    opts = method_options(method, options)
    ds = compute_moduli(packing, base_method(method), fields=fields, **law_kw, **opts)
    label_result(ds, method)
    ds.attrs.update(job_attrs(packing, scene=scene, seed=seed, ks_kn=ks_kn, kn=kn, fields=fields))
    return ds


def label_result(ds: xr.Dataset, method: str) -> xr.Dataset:
    """Tag a result with its study method: ``method`` (the label) and ``boundary``.

    ``calculator`` keeps the registered method that computed it when ``method`` is a
    variant; ``boundary`` is the discrete solve's boundary condition (``periodic`` or
    ``displacement``, from its parameters), absent for the estimates.
    """
    computed = str(ds.attrs.get("method", base_method(method)))
    if method != computed:
        ds.attrs["calculator"] = computed
    ds.attrs["method"] = method
    try:
        params = json.loads(str(ds.attrs.get("parameters", "{}")))
    except ValueError:
        params = {}
    if "boundary" in params:
        ds.attrs["boundary"] = str(params["boundary"])
    return ds


# ------------------------------------------------------------------------- batches
@dataclass(frozen=True)
class BatchItem:
    """One solve of a packing's batch and the job file it is written to.

    ``key`` is the :func:`solve_key` of everything the result depends on; a job file at
    ``path`` whose :data:`KEY_ATTR` equals it, with the :func:`packing_digest` of the
    packing, is the result and is not recomputed.
    """

    ks_kn: float
    method: str
    fields: bool
    path: str
    key: str


def solve_key(**parts: Any) -> str:
    """SHA-256 (16 hex digits) of the JSON of ``parts`` (sorted keys): a job file's key.

    The workflow passes the packing's source, seed and code fingerprint, the solve's law,
    Ks/Kn, method, options and ``fields``, and the fingerprint of the solve code.

    Examples
    --------
    >>> solve_key(method="sc", ks_kn=0.1) == solve_key(ks_kn=0.1, method="sc")
    True
    """
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def packing_digest(packing: Packing) -> str:
    """SHA-256 (16 hex digits) of a packing's geometry and network.

    Positions, radii, cell, contacts and periodic shifts: what a solve reads from it.

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> packing_digest(hexagonal(2, 2)) == packing_digest(hexagonal(2, 2))
    True
    """
    h = hashlib.sha256()
    for name in ("positions", "radii", "cell", "contacts", "shifts"):
        value = getattr(packing, name)
        if value is not None:
            a = np.ascontiguousarray(value)
            h.update(f"{name}{a.dtype.str}{a.shape}".encode() + a.tobytes())
    return h.hexdigest()[:16]


class BatchError(GranmodError, RuntimeError):
    """Solves of a batch failed; ``failures`` names each (scene, seed, Ks/Kn, method)."""

    def __init__(self, message: str, failures: list[tuple[BatchItem, BaseException]]):
        super().__init__(message)
        self.failures = failures


@dataclass
class BatchReport:
    """What :func:`run_batch` did: items reused from their job files, computed, failed."""

    reused: list[BatchItem]
    computed: list[BatchItem]
    failed: list[tuple[BatchItem, BaseException]]


def _is_current(item: BatchItem, digest: str) -> bool:
    """Whether the job file of ``item`` exists, opens, and carries its key and ``digest``."""
    path = Path(item.path)
    if not path.is_file():
        return False
    try:
        with xr.open_dataset(path) as ds:
            return str(ds.attrs.get(KEY_ATTR, "")) == f"{item.key}:{digest}"
    except (OSError, ValueError, RuntimeError):  # unreadable: recompute it
        return False


def _discrete_sweep(packing, law_of, items, options):
    """Discrete results of ``items`` (sorted by Ks/Kn): one analysis per fields flag.

    Returns the results by item and the seconds per item; no result when the sweep fails
    (each solve on its own then names its failure).
    """
    from ..calculators.discrete import sweep_stiffness

    t0 = time.perf_counter()
    out: dict[Any, Any] = {}
    try:
        for fields in (False, True):
            group = [it for it in items if it.fields == fields]
            if group:
                results = sweep_stiffness(
                    packing, [law_of(it.ks_kn) for it in group], fields=fields, **options
                )
                out.update(zip(group, results, strict=True))
    except Exception:  # each solve on its own names its failure
        out = {}
    return out, (time.perf_counter() - t0) / len(items)


def warm_start(history: Sequence[tuple[float, Any]], ks_kn: float) -> Any:
    """Starting tensor of the self-consistent iteration at ``ks_kn`` from solved neighbours.

    ``history``: ``(Ks/Kn, stiffness)`` of the solutions so far, in increasing Ks/Kn. The
    last one, extrapolated along the secant of the last two (linear in Ks/Kn,
    :func:`granmod.calculators.base.secant_start`) when there are two; None (the
    uniform-strain start) when there are none.
    """
    from ..calculators.base import secant_start

    return secant_start(history, ks_kn)


def _stored_stiffness(item: BatchItem, digest: str, store: SolveStore | None) -> Any:
    """The stiffness of a reused solve (its solves record, or its job file); None if unreadable."""
    try:
        if _kept_in(store, item):
            record = store.records[f"{item.key}:{digest}"]["data_vars"]["stiffness"]
            return ResultRecord._variable(record).values
        with xr.open_dataset(item.path) as ds:
            return ds["stiffness"].values
    except (OSError, KeyError, ValueError, RuntimeError):
        return None


def _chain_through_reused(
    history: list[tuple[float, Any]],
    reused: list[BatchItem],
    ks_kn: float,
    digest: str,
    store: SolveStore | None,
    dim: int,
) -> None:
    """Put the reused solutions below ``ks_kn`` (``reused`` in increasing Ks/Kn) in ``history``.

    A batch restarted after an interruption then starts each self-consistent solve from the
    same neighbours as an uninterrupted batch, and gives the same result to the last bit.
    An unreadable one breaks the chain, as a failed solve does.
    """
    while reused and reused[0].ks_kn < ks_kn:
        done = reused.pop(0)
        stiffness = _stored_stiffness(done, digest, store)
        if stiffness is None:
            history.clear()
        else:
            history.append((done.ks_kn, np.asarray(stiffness).reshape(dim**2, -1)))


def _self_consistent_chain(packing, law_of, item, options, history):
    """One self-consistent result, started from the solutions at smaller Ks/Kn."""
    from ..calculators.selfconsistent import SelfConsistentCalculator

    calc = SelfConsistentCalculator(law_of(item.ks_kn), **options)
    calc.initial = warm_start(history, item.ks_kn)
    return calc.compute(packing, fields=item.fields).result


# ------------------------------------------------------------- one file per packing
#: ``granmod_file`` marker of a packing's solves file (:func:`write_solves`).
SOLVES_FORMAT = "solves"


def _plain(value: Any) -> Any:
    """Attributes as JSON values (numpy scalars and arrays as Python numbers and lists)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _variable_record(var: xr.Variable) -> dict[str, Any]:
    return {
        "dims": list(var.dims),
        "dtype": var.dtype.str,
        "data": var.values.tolist(),
        "attrs": _plain(dict(var.attrs)),
    }


def result_record(ds: xr.Dataset) -> dict[str, Any]:
    """A result dataset as plain data (JSON): its coordinates, variables and attributes.

    :meth:`ResultRecord.to_dataset` turns it back into the identical dataset (same
    variables, order, dtypes, values and attributes). Built from ``Dataset.variables``
    (no DataArray per variable): about a millisecond for a moduli-only result.
    """
    from ..io import _netcdf_attrs

    coords = set(ds.coords)
    return {
        "attrs": _plain(_netcdf_attrs(dict(ds.attrs), "result")),
        "coords": {str(n): _variable_record(v) for n, v in ds.variables.items() if n in coords},
        "data_vars": {
            str(n): _variable_record(v) for n, v in ds.variables.items() if n not in coords
        },
    }


@dataclass(frozen=True)
class RecordVariable:
    """One variable of a :class:`ResultRecord`: dims, values and attributes."""

    dims: tuple[str, ...]
    values: np.ndarray
    attrs: dict[str, Any]

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the values."""
        return tuple(self.values.shape)


class ResultRecord:
    """A result read back from a solves file, without building an :class:`xarray.Dataset`.

    What :func:`granmod.study.dataset.combine` reads of a result: ``attrs``,
    ``record[name]`` (``dims``, ``values``, ``attrs``), ``name in record`` and
    ``data_vars``. :meth:`to_dataset` gives the dataset itself.
    """

    def __init__(self, record: Mapping[str, Any]):
        self.attrs: dict[str, Any] = dict(record["attrs"])
        self._coords = {n: self._variable(v) for n, v in record["coords"].items()}
        self.data_vars = {n: self._variable(v) for n, v in record["data_vars"].items()}

    @staticmethod
    def _variable(v: Mapping[str, Any]) -> RecordVariable:
        return RecordVariable(
            tuple(v["dims"]), np.asarray(v["data"], dtype=v["dtype"]), dict(v["attrs"])
        )

    def __getitem__(self, name: str) -> RecordVariable:
        return self.data_vars[name] if name in self.data_vars else self._coords[name]

    def __contains__(self, name: object) -> bool:
        return name in self.data_vars or name in self._coords

    def to_dataset(self) -> xr.Dataset:
        """The result dataset (one constructor call)."""

        def triple(v: RecordVariable) -> tuple[tuple[str, ...], np.ndarray, dict[str, Any]]:
            return (v.dims, v.values, dict(v.attrs))

        return xr.Dataset(
            {n: triple(v) for n, v in self.data_vars.items()},
            coords={n: triple(v) for n, v in self._coords.items()},
            attrs=dict(self.attrs),
        )


def write_solves(
    path: str | Path, records: Sequence[Mapping[str, Any]], *, packing_key: str = ""
) -> Path:
    """Write a packing's solves (:func:`result_record` each) to one JSON file, atomically.

    ``packing_key``: the key of the packing the solves were computed on (the workflow's
    packing key), so that a rerun can reuse the packing file too.
    """
    from ..io import atomic_write, deferred_interrupt

    path = Path(path)
    text = json.dumps(
        {"granmod_file": SOLVES_FORMAT, "packing_key": packing_key, "solves": list(records)}
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as (tmp,), deferred_interrupt():
        tmp.write_text(text)
    return path


def _read_solves_file(path: Path) -> dict[str, Any]:
    from ..errors import ReadError

    try:
        content = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ReadError(f"{path}: cannot read the solves file ({exc})") from None
    if not isinstance(content, dict) or content.get("granmod_file") != SOLVES_FORMAT:
        raise ReadError(f"{path}: not a granmod solves file (granmod_file != {SOLVES_FORMAT!r})")
    return content


def read_solves(path: str | Path) -> list[ResultRecord]:
    """The solves of a solves file (:func:`write_solves`), in the order written.

    ``[r.to_dataset() for r in read_solves(path)]`` are the result datasets.
    """
    return [ResultRecord(r) for r in _read_solves_file(Path(path))["solves"]]


#: Variable attributes that xarray decodes (masks, casts, coordinates): a job file with one
#: of them is read through xarray (:func:`read_job_record`).
_DECODED_ATTRS = frozenset(
    {"_FillValue", "missing_value", "scale_factor", "add_offset", "dtype", "coordinates",
     "_Unsigned", "_Encoding", "calendar", "bounds"}
)  # fmt: skip


def read_job_record(path: str | Path) -> ResultRecord | xr.Dataset:
    """A job file (:func:`granmod.io.write_result`) read as a :class:`ResultRecord`.

    What :func:`granmod.study.dataset.combine` reads of a moduli result, in less than half
    the time of :func:`granmod.io.read_result` (netCDF4 directly, no dataset built): the
    same variables in the same order, dtypes, values and attributes. A file whose
    variables carry attributes that xarray decodes (fill values, scaling, coordinates), or
    that is not marked a result file, is the dataset of :func:`granmod.io.read_result`
    instead (its checks, its messages); an unreadable one is a ReadError.
    """
    import netCDF4

    from ..errors import ReadError
    from ..io import RESULT_FORMAT, read_result

    path = Path(path)
    try:
        with netCDF4.Dataset(path) as nc:
            nc.set_auto_maskandscale(False)
            attrs = {k: nc.getncattr(k) for k in nc.ncattrs()}
            variables = {}
            for name, var in nc.variables.items():
                var_attrs = {k: var.getncattr(k) for k in var.ncattrs()}
                if _DECODED_ATTRS & set(var_attrs):
                    return read_result(path)
                values = np.asarray(var[...])
                if name in nc.dimensions and values.dtype == object:
                    values = values.astype(str)  # an index of labels, as xarray gives it
                variables[name] = (list(var.dimensions), values, var_attrs)
            dims = set(nc.dimensions)
    except (OSError, ValueError, RuntimeError, KeyError) as exc:
        raise ReadError(f"{path}: not a readable netCDF file ({exc})") from None
    if attrs.get("granmod_file") != RESULT_FORMAT:
        return read_result(path)

    def entry(var: tuple[list[str], np.ndarray, dict[str, Any]]) -> dict[str, Any]:
        return {"dims": var[0], "dtype": var[1].dtype.str, "data": var[1], "attrs": var[2]}

    return ResultRecord(
        {
            "attrs": attrs,
            "coords": {n: entry(v) for n, v in variables.items() if n in dims},
            "data_vars": {n: entry(v) for n, v in variables.items() if n not in dims},
        }
    )


def read_job_dataset(path: str | Path) -> xr.Dataset:
    """A job file's dataset: what :func:`granmod.io.read_result` gives, from its record.

    The same variables, values and attributes (:func:`read_job_record`), in about 60 % of
    the time for a file with fields; the variables carry no netCDF ``encoding``.
    """
    rec = read_job_record(path)
    return rec.to_dataset() if isinstance(rec, ResultRecord) else rec


class SolveStore:
    """A packing's solves kept in one file: the ``store`` of :func:`run_batch`.

    Opens the file at ``path`` if there is one (an unreadable one counts as empty: its
    solves are recomputed; the temporary file of a killed write is removed);
    :meth:`is_current` reuses a solve whose key and packing digest match, :meth:`put` keeps
    a computed one, :meth:`write` writes the solves of the batch (and only those) in the
    batch's order.
    """

    def __init__(self, path: str | Path):
        from ..errors import ReadError
        from ..io import remove_stale_temporaries

        self.path = Path(path)
        remove_stale_temporaries(self.path)  # a killed write's leftover
        self.packing_key = ""
        self.records: dict[str, dict[str, Any]] = {}
        if self.path.is_file():
            try:
                content = _read_solves_file(self.path)
            except ReadError:
                return
            self.packing_key = str(content.get("packing_key", ""))
            for r in content["solves"]:
                self.records[str(r["attrs"].get(KEY_ATTR, ""))] = r

    def is_current(self, item: BatchItem, digest: str) -> bool:
        """Whether the file holds ``item``'s solve, with its key, on the packing ``digest``."""
        return f"{item.key}:{digest}" in self.records

    def put(self, item: BatchItem, ds: xr.Dataset) -> None:
        """Keep the computed result ``ds`` of ``item`` (tagged with its key)."""
        self.records[str(ds.attrs[KEY_ATTR])] = result_record(ds)

    def write(
        self,
        items: Sequence[BatchItem | Mapping[str, Any]],
        digest: str,
        packing_key: str = "",
    ) -> Path:
        """Write the solves of ``items`` that are current (computed or reused)."""
        keys = [f"{it.key}:{digest}" for it in _batch_items(items)]
        return write_solves(
            self.path,
            [self.records[k] for k in keys if k in self.records],
            packing_key=packing_key,
        )


def _kept_in(store: SolveStore | None, item: BatchItem) -> TypeGuard[SolveStore]:
    """Whether ``item``'s result lives in ``store`` (a moduli-only solve).

    A solve with fields always has its own job file, which the field figures, Table 2 and
    VTK read.
    """
    return store is not None and not item.fields


def _reusable(item: BatchItem, digest: str, store: SolveStore | None) -> bool:
    """Whether ``item``'s result is current in ``store`` or in its job file."""
    from ..io import remove_stale_temporaries

    if _kept_in(store, item):
        return store.is_current(item, digest)
    remove_stale_temporaries(item.path)  # a killed write's leftover
    return _is_current(item, digest)


def _batch_items(items: Sequence[BatchItem | Mapping[str, Any]]) -> list[BatchItem]:
    """The batch's solves as :class:`BatchItem` (one per Ks/Kn and method, else an error)."""
    out = [it if isinstance(it, BatchItem) else BatchItem(**it) for it in items]
    keys = [(it.ks_kn, it.method) for it in out]
    if len(set(keys)) != len(keys):
        raise ParameterError(f"run_batch: repeated (ks_kn, method) in {keys}")
    return out


def _batch_options(
    items: Sequence[BatchItem], options: Mapping[str, Mapping[str, Any]] | None
) -> dict[str, dict[str, Any]]:
    """Every method label's calculator options, its variant's included, checked up front."""
    out = {m: dict(o) for m, o in (options or {}).items()}
    for it in items:
        out[it.method] = method_options(it.method, out.get(it.method))
    return out


# C901, PLR0913: waived: one batch's grouping of solves by method, fields flag and Ks/Kn;
# the batch's slice of the config as keywords
def run_batch(  # noqa: C901, PLR0913
    packing: Packing,
    *,
    scene: str,
    seed: int,
    kn: float,
    stiffness_unit: str,
    items: Sequence[BatchItem | Mapping[str, Any]],
    options: Mapping[str, Mapping[str, Any]] | None = None,
    progress: Callable[[str], None] | None = None,
    law: Mapping[str, Any] | None = None,
    store: SolveStore | None = None,
) -> BatchReport:
    """Every solve one packing's scene asks for, each written to its job file.

    Parameters
    ----------
    packing : Packing
        The packing of ``(scene, seed)``.
    scene, seed : str, int
        Grid keys (job attributes, error messages).
    kn : float
        Normal contact stiffness, in ``stiffness_unit``; ``Ks = ks_kn * kn`` per item.
    stiffness_unit : str
        Unit of ``kn`` (e.g. ``"kN/m"``).
    items : sequence of BatchItem or mapping
        The solves (``ks_kn``, ``method``, ``fields``, ``path``, ``key``).
    options : mapping, optional
        Method name -> calculator options (a variant label's are merged over the variant's
        own, :func:`granmod.study.grid.method_options`).
    progress : callable, optional
        Called with one line per solve (reused, computed or failed).
    law : mapping, optional
        The scene's :func:`granmod.study.grid.law_parameters`: for a Hertz-Mindlin scene
        every solve is :func:`run_job` with that law (``kn`` and the items' Ks/Kn do not
        apply; one Ks/Kn per method, so nothing is swept or warm-started).
    store : SolveStore, optional
        Where the results go and which are current: by default each item's own job file
        at its ``path`` (:func:`granmod.io.write_result`); a :class:`SolveStore` keeps the
        moduli-only ones in memory instead (one file per packing, :func:`write_solves`),
        while a solve with fields still goes to its job file (its fields are read there).

    Returns
    -------
    BatchReport

    Raises
    ------
    BatchError
        After every other solve was written, when some failed; the message names the
        scene, seed, Ks/Kn and method of each, with its error.
    """
    from ..io import write_result
    from ..laws import LinearContactLaw

    items = _batch_items(items)
    # the packing file's content too: a regenerated or edited packing is never reused
    digest = packing_digest(packing)
    options = _batch_options(items, options)
    say = progress or (lambda _msg: None)

    def law_of(ks: float) -> LinearContactLaw:
        return LinearContactLaw.from_ratio(kn, ks, unit=stiffness_unit)

    def where(it: BatchItem) -> str:
        return f"scene {scene}, seed {seed}, Ks/Kn {it.ks_kn:g}, method {it.method}"

    def held(it: BatchItem) -> Path | str:
        return store.path if _kept_in(store, it) else it.path

    report = BatchReport([], [], [])

    def save(it: BatchItem, ds: xr.Dataset, seconds: float) -> None:
        label_result(ds, it.method)
        ds.attrs.update(
            job_attrs(packing, scene=scene, seed=seed, ks_kn=it.ks_kn, kn=kn, fields=it.fields)
        )
        ds.attrs[KEY_ATTR] = f"{it.key}:{digest}"
        if _kept_in(store, it):
            store.put(it, ds)
        else:
            Path(it.path).parent.mkdir(parents=True, exist_ok=True)
            write_result(ds, it.path)
        report.computed.append(it)
        say(f"computed {where(it)} in {seconds:.3f} s -> {held(it)}")

    def fail(it: BatchItem, exc: BaseException) -> None:
        report.failed.append((it, exc))
        say(f"FAILED {where(it)}: {type(exc).__name__}: {exc}")

    todo: dict[str, list[BatchItem]] = {}
    reused: dict[str, list[BatchItem]] = {}
    for it in items:
        if _reusable(it, digest, store):
            report.reused.append(it)
            reused.setdefault(it.method, []).append(it)
            say(f"reused {where(it)} <- {held(it)}")
        else:
            todo.setdefault(it.method, []).append(it)
    hertz = bool(law) and dict(law or {}).get("law", "linear") != "linear"
    for method, group in todo.items():
        group.sort(key=lambda it: it.ks_kn)
        opts = options.get(method, {})
        if base_method(method) == "discrete" and len(group) > 1 and not hertz:
            results, per = _discrete_sweep(packing, law_of, group, opts)
            for it in group:
                if it in results:
                    save(it, results[it], per)
            group = [it for it in group if it not in results]
        history: list[tuple[float, Any]] = []  # solved (Ks/Kn, stiffness) of the sc chain
        below = sorted(reused.get(method, []), key=lambda it: it.ks_kn)
        for it in group:
            t0 = time.perf_counter()
            try:
                if base_method(method) == "sc" and not hertz:
                    _chain_through_reused(history, below, it.ks_kn, digest, store, packing.dim)
                    ds = _self_consistent_chain(packing, law_of, it, opts, history)
                    history.append((it.ks_kn, ds["stiffness"].values.reshape(packing.dim**2, -1)))
                else:
                    ds = run_job(
                        packing,
                        scene=scene,
                        seed=seed,
                        ks_kn=it.ks_kn,
                        method=method,
                        kn=kn,
                        stiffness_unit=stiffness_unit,
                        fields=it.fields,
                        options=opts,
                        law=law if hertz else None,
                    )
            except Exception as exc:  # reported with its grid point below
                fail(it, exc)
                history.clear()  # a failed neighbour is no start
                continue
            save(it, ds, time.perf_counter() - t0)
    if report.failed:
        lines = [f"{where(it)}: {type(e).__name__}: {e}" for it, e in report.failed]
        raise BatchError(
            f"{len(report.failed)} of {len(items)} solve(s) failed:\n  " + "\n  ".join(lines),
            report.failed,
        )
    return report
