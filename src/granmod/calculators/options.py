"""Declared types and ranges of the method options, and the one parser of their values.

Every calculator declares its options in ``option_specs`` (name -> :class:`Option`) next to
its ``default_parameters``. A value is checked against its declaration when the calculator is
made, whether it comes from Python (``tol=1e-8``) or from the command line as text
(``--option tol=1e-8``): :meth:`Option.parse` turns a text into the declared type and checks
the range, and every bad value raises one :class:`~granmod.errors.ParameterError` naming the
option, the value and what is accepted.

A new method declares its options the same way, e.g.::

    option_specs = {
        "rtol": Option.number(low=0.0, high=1.0, low_open=True, high_open=True),
        "iterations": Option.integer(low=0),
        "preconditioner": Option.choice("jacobi", "none"),
        "max_iter": Option.integer(low=1),
    }

Examples
--------
>>> Option.boolean().parse("relax_rotation", "off")
False
>>> Option.integer(low=0).parse("k", "2")
2
>>> Option.number(low=0.0, high=1.0, low_open=True, high_open=True).parse("tol", "small")
Traceback (most recent call last):
...
granmod.errors.ParameterError: option tol='small' is not accepted: expected a number in (0, 1)
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ParameterError

#: Texts read as booleans (case-insensitive).
TRUE_TEXTS = ("true", "yes", "on", "1")
FALSE_TEXTS = ("false", "no", "off", "0")
#: Texts read as ``None`` for an option that accepts it (case-insensitive).
NONE_TEXTS = ("none", "null")


def _num(v: float) -> str:
    return f"{v:g}"


@dataclass(frozen=True)
class Option:
    """The declared type and range of one method option.

    Parameters
    ----------
    kind : {"bool", "int", "float", "choice", "floats"}
        ``floats``: a list of positive numbers (``semi_axes``), as ``1,2`` or ``[1, 2]``.
    low, high : float, optional
        Range of an ``int`` or ``float`` (inclusive unless ``low_open`` / ``high_open``).
    choices : tuple of str
        The accepted values of a ``choice``.
    nullable : bool
        Whether ``None`` (text ``none`` or ``null``) is accepted (the option's "automatic").
    """

    kind: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    nullable: bool = False

    # ------------------------------------------------------------------ builders
    @classmethod
    def boolean(cls) -> Option:
        """A boolean: ``True``/``False``, or a text of :data:`TRUE_TEXTS` / :data:`FALSE_TEXTS`."""
        return cls("bool")

    @classmethod
    def integer(
        cls, *, low: float | None = None, high: float | None = None, nullable: bool = False
    ) -> Option:
        """An integer in ``[low, high]`` (a float with an integral value is accepted)."""
        return cls("int", low=low, high=high, nullable=nullable)

    @classmethod
    def number(
        cls,
        *,
        low: float | None = None,
        high: float | None = None,
        low_open: bool = False,
        high_open: bool = False,
        nullable: bool = False,
    ) -> Option:
        """A finite number in the range (``low_open``: ``low`` excluded; same for ``high``)."""
        return cls(
            "float", low=low, high=high, low_open=low_open, high_open=high_open, nullable=nullable
        )

    @classmethod
    def choice(cls, *choices: str, nullable: bool = False) -> Option:
        """One of the texts ``choices`` (case-sensitive)."""
        return cls("choice", choices=tuple(choices), nullable=nullable)

    @classmethod
    def numbers(cls, *, nullable: bool = True) -> Option:
        """A list of positive finite numbers (its length is checked by the method)."""
        return cls("floats", nullable=nullable)

    # ------------------------------------------------------------------ description
    def accepted(self) -> str:
        """What is accepted, in words (for the error messages and the docs)."""
        if self.kind == "bool":
            text = "true or false (also yes/no, on/off, 1/0)"
        elif self.kind == "choice":
            text = "one of " + ", ".join(repr(c) for c in self.choices)
        elif self.kind == "floats":
            text = "a list of positive numbers (e.g. 1,2 or [1, 2])"
        else:
            noun = "an integer" if self.kind == "int" else "a number"
            text = noun + self._range()
        return text + (" or none" if self.nullable else "")

    def _range(self) -> str:
        lo, hi = self.low, self.high
        if lo is None and hi is None:
            return ""
        if hi is None:
            return f" > {_num(lo)}" if self.low_open else f" >= {_num(lo)}"  # type: ignore[arg-type]
        if lo is None:
            return f" < {_num(hi)}" if self.high_open else f" <= {_num(hi)}"
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        return f" in {left}{_num(lo)}, {_num(hi)}{right}"

    # ------------------------------------------------------------------ parsing
    def parse(self, name: str, value: Any) -> Any:
        """``value`` (a Python value or a command-line text) as the declared type.

        Raises
        ------
        ParameterError
            Naming the option, the value and what is accepted.
        """
        try:
            return self._parse(value)
        except (TypeError, ValueError, OverflowError):
            raise ParameterError(
                f"option {name}={value!r} is not accepted: expected {self.accepted()}"
            ) from None

    def _parse(self, value: Any) -> Any:
        if isinstance(value, str):
            text = value.strip()
            if self.nullable and text.lower() in NONE_TEXTS:
                return None
        if value is None:
            if self.nullable:
                return None
            raise ValueError("none")
        if self.kind == "bool":
            return _parse_bool(value)
        if self.kind == "int":
            return self._check_range(_parse_int(value))
        if self.kind == "float":
            return self._check_range(_parse_float(value))
        if self.kind == "choice":
            if isinstance(value, str) and value.strip() in self.choices:
                return value.strip()
            raise ValueError(value)
        if self.kind == "floats":
            return _parse_floats(value)
        raise TypeError(f"unknown option kind {self.kind!r}")  # pragma: no cover

    def _check_range(self, v: Any) -> Any:
        lo, hi = self.low, self.high
        if lo is not None and (v < lo or (self.low_open and v == lo)):
            raise ValueError(v)
        if hi is not None and (v > hi or (self.high_open and v == hi)):
            raise ValueError(v)
        return v


def _parse_bool(value: Any) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str):
        text = value.strip().lower()
        if text in TRUE_TEXTS:
            return True
        if text in FALSE_TEXTS:
            return False
    elif isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ValueError(value)


def _parse_int(value: Any) -> int:
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, str):
        text = value.strip()
        try:
            return int(text)
        except ValueError:
            value = float(text)  # "1e3" is 1000; "abc", "true" raise
    if isinstance(value, (float, np.floating)) and math.isfinite(value) and value == int(value):
        return int(value)
    raise ValueError(value)


def _parse_float(value: Any) -> float:
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(value)
    if isinstance(value, str):
        value = value.strip()
    elif not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(value)
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(value)
    return v


def _parse_floats(value: Any) -> list[float]:
    if isinstance(value, str):
        text = value.strip()
        value = json.loads(text) if text.startswith("[") else text.split(",")
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise TypeError(value)
    out = [_parse_float(v) for v in value]
    if not out or any(v <= 0 for v in out):
        raise ValueError(value)
    return out


#: ``(0, 1)``: the tolerances, cuts and tethers that are fractions of a scale.
FRACTION = Option.number(low=0.0, high=1.0, low_open=True, high_open=True)
#: The options of the cell-tensor estimates, shared by every method that builds them.
CELL_OPTIONS: dict[str, Option] = {
    "cell_volume": Option.choice("paper", "laguerre"),
    "relax_rotation": Option.boolean(),
    "pinv_rtol": FRACTION,
}
#: The options of the self-consistent fixed point (:func:`~.selfconsistent.self_consistent`).
SELF_CONSISTENT_OPTIONS: dict[str, Option] = {
    "semi_axes": Option.numbers(),
    "tol": FRACTION,
    "max_iter": Option.integer(low=1),
    "acceleration": Option.choice("anderson", "none"),
    "n_quad": Option.integer(low=2, nullable=True),
}


def parse_options(
    method: str, specs: Mapping[str, Option], values: Mapping[str, Any]
) -> dict[str, Any]:
    """Every value of ``values`` parsed against ``specs`` (the options of ``method``).

    Raises
    ------
    ParameterError
        For an option ``method`` does not have (naming the accepted ones), or a value that
        is not accepted.
    """
    unknown = sorted(set(values) - set(specs))
    if unknown:
        raise ParameterError(
            f"unknown option(s) {unknown} for method {method!r}; accepted: {sorted(specs)}"
        )
    return {k: specs[k].parse(k, v) for k, v in values.items()}


__all__ = [
    "CELL_OPTIONS",
    "FALSE_TEXTS",
    "FRACTION",
    "NONE_TEXTS",
    "SELF_CONSISTENT_OPTIONS",
    "TRUE_TEXTS",
    "Option",
    "parse_options",
]
