"""Method labels, colours and markers: one table (granmod.styles) that every user reads."""

from __future__ import annotations

import pytest

from granmod import figures, study, tradeoff
from granmod.calculators import METHODS
from granmod.styles import (
    METHOD_COLORS,
    METHOD_LABELS,
    METHOD_MARKERS,
    method_color,
    method_label,
    method_marker,
)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_registered_method_has_a_style(method):
    assert method in METHOD_LABELS
    assert method in METHOD_COLORS
    assert method in METHOD_MARKERS


def test_styles_are_distinct():
    base = sorted(METHODS)
    assert len({METHOD_COLORS[m] for m in base}) == len(base)
    assert len({METHOD_MARKERS[m] for m in base}) == len(base)


def test_variants_of_the_tradeoff_study():
    assert method_label("cluster3", short=True) == "cluster k=3"
    assert method_label("sc_cluster1", short=True) == "sc over cluster k=1"
    assert method_label("uniform", short=True) == "uniform"
    assert method_label("uniform") == "uniform strain"
    assert method_marker("cluster2") == METHOD_MARKERS["cluster"]
    assert method_color("no such method") == "gray"
    assert method_label("no such method") == "no such method"


def test_users_read_the_one_table():
    assert study.METHOD_LABELS is METHOD_LABELS
    assert figures.METHOD_LABELS is METHOD_LABELS
    colors, labels = figures._style({"colors": {"sc": "tab:pink"}})
    assert colors == {**METHOD_COLORS, "sc": "tab:pink"}
    assert labels == METHOD_LABELS
    assert tradeoff._style("local") == {
        "color": METHOD_COLORS["local"],
        "marker": METHOD_MARKERS["local"],
    }
