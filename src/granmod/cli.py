"""The ``granmod`` command line: argument parsing, then one call of the Python API each.

Results go to stdout (JSON with ``--json``); progress and warnings go to stderr, warnings as
one line each (``granmod: warning: ...``). Errors exit non-zero with one line
(``granmod: error: ...``) and no traceback (``--traceback`` shows it), and never leave a
partial output file (every writer of :mod:`granmod.io` is atomic).

=========  ==================================================================
command    API call
=========  ==================================================================
pack       :func:`granmod.generate.preset` / :func:`~granmod.generate.generate_packing`,
           then :func:`granmod.io.write_packing`
import     :func:`granmod.io.read_csv_packing` (or :mod:`granmod.dem` readers), then
           :func:`~granmod.io.write_packing`
export     :func:`granmod.io.read_packing`, then :func:`~granmod.io.write_csv_packing`
info       :func:`granmod.io.read_packing` and :meth:`granmod.Packing.summary`
moduli     :func:`granmod.calculators.compute_moduli` (``-o``: :func:`granmod.io.write_result`)
=========  ==================================================================

Exit codes: 0 success, 1 error, 2 usage error, 130 interrupted. The module imports only the
standard library at import time (numpy and the rest come inside :func:`main`), so that an
interrupt at any moment, start-up included, exits with 130.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any, TextIO

from .errors import GranmodError

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """A command-line usage error (bad or missing option)."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are exceptions, printed by :func:`main` as one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{message} (see '{self.prog} --help')")


# --------------------------------------------------------------------------- progress
class ProgressBar:
    """A progress bar on stderr, drawn only for work that takes more than ``delay`` seconds.

    Call it with the completed fraction (the ``progress`` callback of the generator); without
    calls it shows the elapsed time. Drawn only when ``stream`` is a terminal and not
    ``quiet``; the line is cleared when the block ends.

    Examples
    --------
    >>> import io
    >>> with ProgressBar("working", stream=io.StringIO()) as bar:
    ...     bar(0.5)
    """

    def __init__(
        self,
        label: str,
        *,
        stream: TextIO | None = None,
        quiet: bool = False,
        delay: float = 1.0,
        interval: float = 0.2,
        width: int = 28,
    ) -> None:
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = not quiet and bool(isatty and isatty())
        self.delay, self.interval, self.width = delay, interval, width
        self.fraction: float | None = None
        self.status_line: str | None = None
        self.drawn = False
        self._start = time.perf_counter()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def __call__(self, fraction: float) -> None:
        """Record the completed fraction in [0, 1]."""
        with contextlib.suppress(TypeError, ValueError):
            self.fraction = min(max(float(fraction), 0.0), 1.0)

    def status(self, text: str) -> None:
        """Record a status line (e.g. an iteration and its estimated error) to show."""
        self.status_line = str(text)

    def render(self) -> str:
        """The current line (without the carriage return)."""
        elapsed = time.perf_counter() - self._start
        if self.fraction is None:
            note = f": {self.status_line}" if self.status_line else " ..."
            return f"granmod: {self.label}{note} {elapsed:.0f} s"
        done = round(self.fraction * self.width)
        bar = "#" * done + "." * (self.width - done)
        return f"granmod: {self.label} [{bar}] {100 * self.fraction:3.0f}% {elapsed:.0f} s"

    def draw(self) -> None:
        """Draw the line now (if enabled)."""
        if not self.enabled:
            return
        with self._lock:
            self.stream.write("\r" + self.render() + "\033[K")
            self.stream.flush()
            self.drawn = True

    def clear(self) -> None:
        """Erase the line (before a warning is printed, and at the end)."""
        with self._lock:
            if self.drawn:
                self.stream.write("\r\033[K")
                self.stream.flush()
                self.drawn = False

    def _run(self) -> None:
        if self._stop.wait(self.delay):
            return
        while not self._stop.is_set():
            self.draw()
            self._stop.wait(self.interval)

    def __enter__(self) -> ProgressBar:
        global _ACTIVE_BAR
        self._start = time.perf_counter()
        if self.enabled:
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()
        _ACTIVE_BAR = self
        return self

    def __exit__(self, *exc: object) -> None:
        global _ACTIVE_BAR
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.clear()
        _ACTIVE_BAR = None


_ACTIVE_BAR: ProgressBar | None = None


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """Print a warning as one line on stderr: ``granmod: warning: ...``."""
    from .errors import GranmodWarning

    if _ACTIVE_BAR is not None:
        _ACTIVE_BAR.clear()
    text = _one_line(str(message))
    if not issubclass(category, GranmodWarning):
        text = f"{category.__name__}: {text}"
    print(f"granmod: warning: {text}", file=sys.stderr)


# --------------------------------------------------------------------------- output
def _one_line(text: str) -> str:
    return " ".join(text.split())


def _jsonable(value: Any) -> Any:
    """Plain JSON (NaN and inf become null; numpy types become Python types)."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _print_json(data: Any) -> None:
    print(json.dumps(_jsonable(data), indent=2, allow_nan=False))


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def _print_table(rows: dict[str, Any], indent: str = "") -> None:
    width = max((len(k) for k in rows), default=0)
    for key, value in rows.items():
        print(f"{indent}{key:<{width}}  {_fmt(value)}")


def _print_packing(summary: dict[str, Any], attrs: dict[str, Any] | None = None) -> None:
    rows = {k: v for k, v in summary.items() if k != "fabric"}
    if attrs:
        for key in ("void_ratio", "coordination"):
            target = attrs.get(f"target_{key}")
            if target is not None and key in rows:
                rows[key] = f"{rows[key]:.6g} (target {_fmt(target)})"
        # what the targets cost: overlaps, and overlapping pairs without a bond
        for key, label in (
            ("nominal_void_ratio", "nominal_void_ratio (overlaps counted twice)"),
            ("max_overlap", "max_overlap (x (Ra + Rb))"),
            ("max_bonded_gap", "max_bonded_gap (x (Ra + Rb))"),
            ("n_unbonded_overlaps", "n_unbonded_overlaps"),
        ):
            if key in attrs:
                rows[label] = attrs[key]
    _print_table(rows)


# --------------------------------------------------------------------------- parsing
def _floats(text: str) -> list[float]:
    """``"4.05,4.05"`` -> [4.05, 4.05] (for --cell)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive lengths, got {text!r}")
    return values


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _option(text: str) -> tuple[str, str]:
    """``"tol=1e-10"`` -> ("tol", "1e-10"): the value stays text, parsed by the method.

    Every method declares the type and range of its options
    (:mod:`granmod.calculators.options`); the calculator parses the text against them, so
    that ``relax_rotation=off`` is false and ``tol=small`` is one clear error.
    """
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return key.strip().replace("-", "_"), raw.strip()


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``granmod`` (built at each call: methods are looked up then)."""
    from . import __version__
    from .calculators import METHODS

    parser = _Parser(
        prog="granmod",
        description="Micromechanics of bonded granular solids: periodic packings and their "
        "effective elastic stiffness (discrete network solve, Misra & Chang estimates).",
    )
    parser.add_argument("--version", action="version", version=f"granmod {__version__}")
    parser.add_argument(
        "--traceback", action="store_true", help="show the Python traceback of an error"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    common = _Parser(add_help=False)
    common.add_argument("--json", action="store_true", help="print the result as JSON")
    common.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    common.add_argument("--traceback", action="store_true", help=argparse.SUPPRESS)

    p = sub.add_parser(
        "pack",
        parents=[common],
        help="generate a random dense periodic packing",
        description="Generate a random jammed (or nearly jammed) periodic packing with a "
        "target void ratio and coordination number, or a preset of the paper (Table 1).",
    )
    p.add_argument("--preset", help="named packing of the paper: A or B")
    p.add_argument(
        "--radii",
        metavar="SPEC",
        help="radii: R1:N1,R2:N2,... or uniform:LOW,HIGH,N or lognormal:MEDIAN,SIGMA,N",
    )
    p.add_argument("--void-ratio", type=_finite, help="target void ratio e")
    p.add_argument("--coordination", type=_finite, help="target coordination number z")
    p.add_argument("--dim", type=int, choices=(2, 3), help="dimension (default 2)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--gap-tolerance", type=_finite, help="largest bonded gap / overlap, relative to Ra+Rb"
    )
    p.add_argument(
        "--pressure",
        type=_finite,
        help="compress Hertzian grains (--young, --poisson) to this mean stress instead of "
        "a target void ratio and coordination (unit of --young; 2D: times mm)",
    )
    p.add_argument("--young", type=_finite, help="Young's modulus E of the grains (--pressure)")
    p.add_argument("--poisson", type=_finite, help="Poisson's ratio of the grains (--pressure)")
    p.add_argument("--young-unit", default="MPa", help="unit of --young (default MPa)")
    p.add_argument("-o", "--output", required=True, help="packing file to write (netCDF)")
    p.set_defaults(func=cmd_pack)

    p = sub.add_parser(
        "import",
        parents=[common],
        help="import a packing from CSV files",
        description="Import a packing made elsewhere from a particles CSV (x,y,radius or "
        "x,y,z,radius) and an optional contacts CSV (i,j,shift_x,shift_y[,shift_z]).",
    )
    p.add_argument("particles", help="particles file (CSV, LAMMPS dump or YADE text)")
    p.add_argument(
        "--format",
        choices=("csv", "lammps", "yade"),
        default="csv",
        help="particles file format: csv (default), lammps (LAMMPS/LIGGGHTS text dump, "
        "periodic box from the file) or yade (yade.export.text)",
    )
    p.add_argument("--contacts", help="contacts CSV file (default: found from the geometry)")
    p.add_argument(
        "--cell", type=_floats, help="cell lengths, e.g. 4.05,4.05 (csv and yade; required)"
    )
    p.add_argument(
        "--dim", type=int, choices=(2, 3), default=3, help="lammps: 2 for disks (default 3)"
    )
    p.add_argument(
        "--gap-tolerance",
        type=_finite,
        help="largest gap relative to Ra+Rb, for finding contacts (default 1e-6) and for "
        "accepting given contacts (default 0.25)",
    )
    p.add_argument("--length-unit", default="mm", help="unit of the lengths (default mm)")
    p.add_argument(
        "--allow-unbonded-overlaps",
        action="store_true",
        help="accept particles that overlap without a bond in the contacts file (a warning "
        "with their count instead of an error)",
    )
    p.add_argument("-o", "--output", required=True, help="packing file to write (netCDF)")
    p.set_defaults(func=cmd_import)

    p = sub.add_parser(
        "export",
        parents=[common],
        help="export a packing to CSV files",
        description="Export a packing to the CSV files 'granmod import' reads.",
    )
    p.add_argument("packing", help="packing file (netCDF)")
    p.add_argument("--particles", required=True, help="particles CSV file to write")
    p.add_argument("--contacts", help="contacts CSV file to write")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "info",
        parents=[common],
        help="describe a packing (or a result) file",
        description="Print the measures of a packing: particles, contacts, cell, void "
        "ratio, coordination, rattlers, fabric (or the summary of a result file).",
    )
    p.add_argument("packing", help="packing file (netCDF)")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser(
        "moduli",
        parents=[common],
        help="effective stiffness of a packing",
        description="Effective elastic stiffness, moduli and diagnostics of a packing by "
        "the discrete network solve or a micromechanical estimate.",
    )
    p.add_argument("packing", help="packing file (netCDF)")
    p.add_argument(
        "--method", choices=sorted(METHODS), default="discrete", help="method (default discrete)"
    )
    p.add_argument(
        "--law",
        choices=("linear", "hertz-mindlin"),
        default="linear",
        help="contact law: linear springs --kn, --ks-kn (the paper's; default) or "
        "hertz-mindlin: per-contact Kn, Ks from the overlaps and --young, --poisson",
    )
    p.add_argument("--kn", type=_finite, help="normal contact stiffness Kn (linear law)")
    p.add_argument("--ks-kn", type=_finite, help="ratio Ks/Kn (linear law)")
    p.add_argument(
        "--young",
        type=_finite,
        help="Young's modulus E of the grains (hertz-mindlin; default: the packing's record)",
    )
    p.add_argument(
        "--poisson",
        type=_finite,
        help="Poisson's ratio of the grains (hertz-mindlin; default: the packing's record)",
    )
    p.add_argument(
        "--stiffness-unit",
        help="unit of Kn (linear; default N/m) or of E (hertz-mindlin; default the "
        "packing's record, else MPa); attribute only",
    )
    p.add_argument(
        "--option",
        type=_option,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="method option, repeatable, e.g. --option tol=1e-10 --option relax_rotation=off; "
        "checked against the method's declared type and range (see docs/cli.md)",
    )
    p.add_argument(
        "--no-fields", action="store_true", help="stiffness only (no per-contact fields)"
    )
    p.add_argument("-o", "--output", help="write the full result dataset (netCDF)")
    p.set_defaults(func=cmd_moduli)
    return parser


# --------------------------------------------------------------------------- commands
def cmd_pack(args: argparse.Namespace) -> None:
    """``granmod pack``: generate a packing and write it."""
    try:
        from . import generate
    except ImportError as exc:  # pragma: no cover - the generator ships with granmod
        raise GranmodError(f"the packing generator is not available ({exc})") from None
    from .io import check_output_path, write_packing

    check_output_path(args.output, what="-o")
    if args.pressure is not None:
        packing = _pack_at_pressure(args)
    else:
        if args.young is not None or args.poisson is not None:
            raise UsageError("--young and --poisson go with --pressure")
        packing = _pack_to_targets(args, generate)
    path = write_packing(packing, args.output)
    summary = packing.summary()
    if args.json:
        _print_json({"output": str(path), **summary, "attrs": packing.attrs})
    else:
        print(f"wrote {path}")
        _print_packing(summary, packing.attrs)
        if args.pressure is not None:
            a = packing.attrs
            print(
                f"pressure  {a['pressure']:.6g} {a['pressure_unit']} "
                f"(target {a['target_pressure']:.6g})"
            )


def _pack_at_pressure(args: argparse.Namespace) -> Any:
    from . import generate
    from .pressure import compress_to_pressure

    wrong = [
        o
        for o, v in (
            ("--preset", args.preset),
            ("--void-ratio", args.void_ratio),
            ("--coordination", args.coordination),
            ("--gap-tolerance", args.gap_tolerance),
        )
        if v is not None
    ]
    if wrong:
        raise UsageError(f"--pressure sets the density and the contacts; drop {', '.join(wrong)}")
    missing = [
        o for o, v in (("--radii", args.radii), ("--young", args.young),
                       ("--poisson", args.poisson)) if v is None
    ]  # fmt: skip
    if missing:
        raise UsageError(f"pack --pressure needs {', '.join(missing)}")
    sizes = generate.parse_radii(args.radii)
    with ProgressBar("compressing to pressure", quiet=args.quiet) as bar:
        return compress_to_pressure(
            sizes,
            pressure=args.pressure,
            young=args.young,
            poisson=args.poisson,
            dim=args.dim or 2,
            seed=args.seed,
            young_unit=args.young_unit,
            progress=bar,
        )


def _pack_to_targets(args: argparse.Namespace, generate: Any) -> Any:
    overrides = {
        k: v
        for k, v in (
            ("void_ratio", args.void_ratio),
            ("coordination", args.coordination),
            ("dim", args.dim),
            ("gap_tolerance", args.gap_tolerance),
        )
        if v is not None
    }
    with ProgressBar("generating packing", quiet=args.quiet) as bar:
        if args.preset is not None:
            if args.radii is not None:
                raise UsageError("give either --preset or --radii, not both")
            packing = generate.preset(args.preset, seed=args.seed, progress=bar, **overrides)
        else:
            missing = [
                opt
                for opt, v in (
                    ("--radii", args.radii),
                    ("--void-ratio", args.void_ratio),
                    ("--coordination", args.coordination),
                )
                if v is None
            ]
            if missing:
                raise UsageError(
                    "pack needs --preset, or --radii with --void-ratio and --coordination "
                    f"(missing {', '.join(missing)})"
                )
            sizes = generate.parse_radii(args.radii)
            packing = generate.generate_packing(
                sizes, seed=args.seed, progress=bar, **({"dim": 2} | overrides)
            )
    return packing


def cmd_import(args: argparse.Namespace) -> None:
    """``granmod import``: read CSV files, write a packing file."""
    from .io import check_output_path, read_csv_packing, write_packing

    check_output_path(args.output, inputs=(args.particles, args.contacts), what="-o")
    common = {"gap_tolerance": args.gap_tolerance, "length_unit": args.length_unit}
    if args.format == "lammps":
        from .dem import read_lammps_dump

        if args.cell is not None:
            raise UsageError("--format lammps reads the cell from the dump; drop --cell")
        packing = read_lammps_dump(args.particles, args.contacts, dim=args.dim, **common)
    else:
        if args.cell is None:
            raise UsageError(f"--format {args.format} needs --cell")
        if args.format == "yade":
            from .dem import read_yade_text

            packing = read_yade_text(args.particles, args.contacts, cell=args.cell, **common)
        else:
            packing = read_csv_packing(
                args.particles,
                args.contacts,
                cell=args.cell,
                unbonded_overlaps="warn" if args.allow_unbonded_overlaps else "error",
                **common,
            )
    path = write_packing(packing, args.output)
    summary = packing.summary()
    if args.json:
        _print_json({"output": str(path), **summary, "gap_tolerance": packing.gap_tolerance})
    else:
        print(f"wrote {path}")
        _print_packing({**summary, "gap_tolerance": packing.gap_tolerance})


def cmd_export(args: argparse.Namespace) -> None:
    """``granmod export``: read a packing file, write CSV files."""
    import numpy as np

    from .io import check_output_path, read_packing, write_csv_packing

    check_output_path(args.particles, inputs=(args.packing,), what="--particles")
    if args.contacts:
        check_output_path(args.contacts, inputs=(args.packing, args.particles), what="--contacts")
    packing = read_packing(args.packing)
    paths = write_csv_packing(packing, args.particles, args.contacts)
    again, note = import_command(packing, paths[0], paths[1] if args.contacts else None)
    if args.json:
        _print_json(
            {
                "particles": str(paths[0]),
                "contacts": str(paths[1]) if args.contacts else None,
                "cell": np.diag(packing.cell).tolist(),
                "gap_tolerance": packing.gap_tolerance,
                "length_unit": packing.length_unit,
                "n_particles": packing.n_particles,
                "n_contacts": packing.n_contacts,
                "import_command": again,
                "note": note,
            }
        )
    else:
        print("wrote " + ", ".join(str(p) for p in paths))
        if note:
            print(f"note: {note}")
        if again:
            print(f"import again with: {again}")


def import_command(
    packing: Any, particles: Any, contacts: Any | None
) -> tuple[str | None, str | None]:
    """The ``granmod import`` command that gives ``packing`` back from its CSV export.

    Returns the command (None when the files alone cannot give the same contacts) and a note
    (None when there is nothing to say). With a contacts file the bonds are read as they
    are; without one they are found from the geometry, which gives the same bonds only when
    every pair within the largest bonded gap is bonded.
    """
    import numpy as np

    from .contacts import find_contacts, same_contacts, unbonded_overlaps
    from .io import GEOMETRY_GAP_TOLERANCE

    cell = ",".join(repr(float(v)) for v in np.diag(packing.cell))
    tail = f" --cell {cell} --length-unit {packing.length_unit}"
    p = packing
    if contacts is not None:
        again = f"granmod import {particles} --contacts {contacts}"
        again += f" --gap-tolerance {packing.gap_tolerance!r}"
        pairs, _, _ = unbonded_overlaps(p.positions, p.radii, p.cell, p.contacts, p.shifts)
        note = None
        if pairs.shape[0]:
            again += " --allow-unbonded-overlaps"
            note = f"{pairs.shape[0]} pair(s) of particles overlap without a bond"
        return again + tail, note
    gap = float(np.max(p.gaps / (p.radii[p.contacts[:, 0]] + p.radii[p.contacts[:, 1]])))
    gap = max(gap, GEOMETRY_GAP_TOLERANCE) if p.n_contacts else GEOMETRY_GAP_TOLERANCE
    found = find_contacts(p.positions, p.radii, p.cell, gap)
    if not same_contacts(p.contacts, p.shifts, *found):
        return None, (
            f"the contacts are not in the CSV files and the geometry does not give them back "
            f"(pairs within the largest bonded gap {gap:.3g} x (Ra + Rb) are not all bonded); "
            "export them with --contacts to import the same packing"
        )
    again = f"granmod import {particles}"
    if gap > GEOMETRY_GAP_TOLERANCE:
        again += f" --gap-tolerance {gap!r}"
    return again + tail, None


def cmd_info(args: argparse.Namespace) -> None:
    """``granmod info``: the summary of a packing (or of a result) file."""
    from .io import RESULT_FORMAT, read_packing, read_result
    from .results import summary as result_summary

    try:
        packing = read_packing(args.packing)
    except GranmodError as exc:
        if f"granmod_file = {RESULT_FORMAT!r}" not in str(exc):
            raise
        _print_result(result_summary(read_result(args.packing)), args.json)
        return
    summary = packing.summary()
    if args.json:
        _print_json({**summary, "gap_tolerance": packing.gap_tolerance, "attrs": packing.attrs})
    else:
        _print_packing({**summary, "gap_tolerance": packing.gap_tolerance}, packing.attrs)
        if packing.attrs:
            print("attrs:")
            _print_table(packing.attrs, indent="  ")


def cmd_moduli(args: argparse.Namespace) -> None:
    """``granmod moduli``: effective stiffness by one method (one compute_moduli call)."""
    from .calculators import compute_moduli
    from .io import check_output_path, read_packing, write_result
    from .progress import reporting
    from .results import summary as result_summary

    if args.output:
        check_output_path(args.output, inputs=(args.packing,), what="-o")
    if args.law == "linear":
        missing = [o for o, v in (("--kn", args.kn), ("--ks-kn", args.ks_kn)) if v is None]
        if missing:
            raise UsageError(f"law linear needs {' and '.join(missing)}")
        if args.young is not None or args.poisson is not None:
            raise UsageError("--young and --poisson are for --law hertz-mindlin")
        law_kw: dict[str, Any] = {"kn": args.kn, "ks_kn": args.ks_kn}
    else:
        given = [o for o, v in (("--kn", args.kn), ("--ks-kn", args.ks_kn)) if v is not None]
        if given:
            raise UsageError(
                f"{' and '.join(given)}: law hertz-mindlin takes the stiffness from the "
                "overlaps and --young, --poisson"
            )
        law_kw = {"law": "hertz-mindlin", "young": args.young, "poisson": args.poisson}
    packing = read_packing(args.packing)
    options = dict(args.option)
    bar = ProgressBar(f"computing moduli ({args.method})", quiet=args.quiet)
    with bar, reporting(bar.status):
        try:
            calculator_ready(args.method)
        except ImportError as exc:
            raise GranmodError(
                f"method {args.method!r} is not available in this installation ({exc})"
            ) from None
        ds = compute_moduli(
            packing,
            args.method,
            stiffness_unit=args.stiffness_unit,
            **law_kw,
            fields=not args.no_fields,
            **options,
        )
    if args.output:
        write_result(ds, args.output)
    _print_result(result_summary(ds), args.json, args.output)


def calculator_ready(method: str) -> None:
    """Import the module of ``method`` (ImportError if it is missing)."""
    from importlib import import_module

    from .calculators import METHODS

    spec = METHODS.get(method)
    if isinstance(spec, str):
        import_module(spec.split(":")[0])


def _print_result(summary: dict[str, Any], as_json: bool, output: str | None = None) -> None:
    if as_json:
        _print_json(summary)
        return
    if output:
        print(f"wrote {output}")
    print(
        f"method {summary['method']} ({summary['dim']}D), stiffness in "
        f"{summary['stiffness_unit']}, Voigt order {', '.join(summary['voigt_order'])}"
    )
    law = summary.get("contact_law") or {}
    if law.get("kn") is not None:
        print(
            f"contact law: Kn {_fmt(law['kn'])} {law['unit']}, Ks {_fmt(law['ks'])} {law['unit']}"
        )
    print("stiffness_voigt:")
    for row in summary["stiffness_voigt"]:
        print("  " + " ".join(f"{v:12.6g}" for v in row))
    print("moduli:")
    _print_table(summary["moduli"], indent="  ")
    if summary.get("diagnostics"):
        print("diagnostics:")
        _print_table(summary["diagnostics"], indent="  ")


# --------------------------------------------------------------------------- main
def _error_text(exc: BaseException) -> str:
    if isinstance(exc, OSError) and not isinstance(exc, GranmodError) and exc.filename:
        return f"{exc.filename}: {exc.strerror or exc}"
    text = _one_line(str(exc))
    if not isinstance(exc, (GranmodError, OSError, UsageError)):
        text = f"unexpected {type(exc).__name__}: {text} (rerun with --traceback to report it)"
    return text or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``granmod`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    show_traceback = "--traceback" in argv
    from .errors import GranmodWarning

    with warnings.catch_warnings():
        warnings.simplefilter("always", GranmodWarning)
        warnings.showwarning = _show_warning
        try:
            parser = build_parser()
            try:
                args = parser.parse_args(argv)
            except SystemExit as exc:  # --help, --version
                return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
            if args.command is None:
                parser.print_help(sys.stderr)
                return EXIT_USAGE
            func: Callable[[argparse.Namespace], None] = args.func
            func(args)
            return EXIT_OK
        except UsageError as exc:
            print(f"granmod: error: {_one_line(str(exc))}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("granmod: error: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except BrokenPipeError:  # e.g. `granmod info p.nc --json | head -1`
            with contextlib.suppress(Exception):  # no second error when Python flushes stdout
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return EXIT_OK
        except Exception as exc:
            if show_traceback:
                raise
            print(f"granmod: error: {_error_text(exc)}", file=sys.stderr)
            return EXIT_ERROR


def run() -> None:
    """The ``granmod`` program: :func:`main`, then exit with its code.

    Once :func:`main` has returned, SIGINT is ignored: an interrupt while the interpreter
    shuts down (numpy and the solver libraries take a moment to unload) would otherwise kill
    the process by the signal after the work is complete. An interrupted run leaves through
    :func:`exit_interrupted`.
    """
    import signal

    try:
        code = main()
    except KeyboardInterrupt:  # a second Ctrl-C while the first one was reported
        code = EXIT_INTERRUPTED
    with contextlib.suppress(ValueError):  # not the main thread
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if code == EXIT_INTERRUPTED:
        exit_interrupted()
    sys.exit(code)


def exit_interrupted() -> None:
    """Leave the process at once with code 130 (stdout and stderr flushed first).

    Not through :func:`sys.exit`: CPython marks the process for an exit by SIGINT once a
    KeyboardInterrupt has propagated out of any ``exec``/``eval`` of a string (libraries do
    that while they import, e.g. scipy's ``exec("from numpy import *")``), even when the
    interrupt was then caught, and ``python -m granmod`` would die by the signal after
    printing "interrupted". The interrupted work is abandoned and the writers of
    :mod:`granmod.io` have already removed their temporary files, so nothing is left to
    finalise.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed or broken pipe
            stream.flush()
    os._exit(EXIT_INTERRUPTED)


if __name__ == "__main__":  # pragma: no cover
    run()
