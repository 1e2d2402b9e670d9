"""How methods are named and drawn: the one table of labels, colours and markers.

The study tables, the paper's figures (:mod:`granmod.figures`), the speed/accuracy study
(:mod:`granmod.tradeoff`) and the workflow's figure options all read these; a configuration
may override labels and colours per method (``figures.colors``/``figures.labels`` of the
workflow config), but the defaults live here only.

Method keys are the registered method names (:data:`granmod.calculators.METHODS`), the
study's method variants (:data:`granmod.study.grid.METHOD_VARIANTS`: ``discrete-displacement``,
the discrete solve with the paper's displacement boundary, eqn 10; ``discrete-prestress``,
``uniform-prestress``, ``sc-prestress`` and ``krylov-prestress``, with the geometric
stiffness of the contact forces) and the variants of the
speed/accuracy study: ``cluster<k>`` (cluster estimate of order ``k``),
``sc_cluster<k>`` (self-consistent over order-``k`` cluster tensors) and ``krylov<rtol>``
(the Krylov estimate to the relative tolerance ``rtol``).
"""

from __future__ import annotations

import re

__all__ = [
    "METHOD_COLORS",
    "METHOD_LABELS",
    "METHOD_LINESTYLES",
    "METHOD_MARKERS",
    "method_color",
    "method_label",
    "method_linestyle",
    "method_marker",
]

#: Labels of the paper's figures and tables (the paper's names in brackets).
METHOD_LABELS: dict[str, str] = {
    "discrete": "discrete (computer simulation)",
    "discrete-displacement": "discrete, displacement boundary (eqn 10)",
    "discrete-prestress": "discrete with prestress",
    "uniform": "uniform strain",
    "uniform-prestress": "uniform strain with prestress",
    "local": "local fluctuation",
    "sc": "self-consistent (present)",
    "sc-prestress": "self-consistent with prestress",
    "cluster": "cluster estimate",
    "krylov": "Krylov estimate",
    "krylov-prestress": "Krylov estimate with prestress",
}
#: Line and marker colours (matplotlib colour names).
METHOD_COLORS: dict[str, str] = {
    "discrete": "black",
    "discrete-displacement": "tab:brown",
    "discrete-prestress": "dimgray",
    "uniform": "tab:red",
    "uniform-prestress": "lightcoral",
    "local": "tab:green",
    "sc": "tab:blue",
    "sc-prestress": "lightskyblue",
    "cluster": "tab:olive",
    "krylov": "tab:orange",
    "krylov-prestress": "navajowhite",
    "cluster0": "tab:olive",
    "cluster1": "tab:cyan",
    "cluster2": "tab:purple",
    "cluster3": "navy",
    "sc_cluster1": "tab:pink",
    "krylov0.1": "gold",
    "krylov0.03": "orange",
    "krylov0.01": "darkorange",
    "krylov0.001": "saddlebrown",
}
#: Marker symbols (matplotlib).
METHOD_MARKERS: dict[str, str] = {
    "discrete": "D",
    "discrete-displacement": "v",
    "discrete-prestress": "d",
    "uniform": "s",
    "uniform-prestress": "s",
    "local": "^",
    "sc": "o",
    "sc-prestress": "o",
    "cluster": "p",
    "krylov": "*",
    "krylov-prestress": "*",
}
#: Line styles (matplotlib); every other method draws solid lines.
METHOD_LINESTYLES: dict[str, str] = {
    "discrete-displacement": "--",
    "discrete-prestress": "--",
    "uniform-prestress": "--",
    "sc-prestress": "--",
    "krylov-prestress": "--",
}
_FALLBACK_COLOR = "gray"
_FALLBACK_MARKER = "x"
_VARIANT = re.compile(r"^(sc_)?cluster(\d+)$")
_KRYLOV = re.compile(r"^krylov(\d[\d.e-]*)$")


def method_label(method: str, *, short: bool = False) -> str:
    """Display name of ``method``.

    Parameters
    ----------
    method : str
        A method key (module docstring); unknown keys are returned unchanged.
    short : bool
        The method key itself for the registered methods, and ``"cluster k=<k>"`` /
        ``"sc over cluster k=<k>"`` for the variants (the speed/accuracy tables), instead of
        the figure labels of :data:`METHOD_LABELS`.

    Returns
    -------
    str

    Examples
    --------
    >>> method_label("sc"), method_label("cluster2", short=True)
    ('self-consistent (present)', 'cluster k=2')
    """
    krylov = _KRYLOV.match(method)
    if krylov:
        return f"krylov rtol={krylov.group(1)}"
    variant = _VARIANT.match(method)
    if variant:
        order = variant.group(2)
        return f"sc over cluster k={order}" if variant.group(1) else f"cluster k={order}"
    return method if short else METHOD_LABELS.get(method, method)


def method_color(method: str) -> str:
    """Colour of ``method`` (:data:`METHOD_COLORS`; gray for an unknown key)."""
    return METHOD_COLORS.get(method, _FALLBACK_COLOR)


def method_marker(method: str) -> str:
    """Marker of ``method`` (:data:`METHOD_MARKERS`; the family's marker for ``cluster<k>``)."""
    variant = _VARIANT.match(method)
    if variant and not variant.group(1):
        method = "cluster"
    return METHOD_MARKERS.get(method, _FALLBACK_MARKER)


def method_linestyle(method: str) -> str:
    """Line style of ``method`` (:data:`METHOD_LINESTYLES`; solid for every other key)."""
    return METHOD_LINESTYLES.get(method, "-")
