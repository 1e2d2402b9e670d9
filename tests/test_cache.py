"""The results cache of :class:`granmod.calculators.Calculator` is keyed on content.

One calculator reused over packings, laws and parameters must give, every time, what a fresh
calculator gives; a change made in place must be seen.
"""

from __future__ import annotations

import gc
import warnings

import numpy as np
import pytest

from granmod.calculators import METHODS, get_calculator
from granmod.errors import GranmodWarning, ParameterError
from granmod.lattices import hexagonal, square
from granmod.laws import LinearContactLaw


def _computed(ds):
    """The computed variables of a result (diagnostics such as the wall time excluded)."""
    return {k: v.values for k, v in ds.data_vars.items() if v.attrs.get("role") != "diagnostic"}


def _assert_same_as_fresh(calc, packing, *, fields=True):
    fresh = get_calculator(calc.name, calc.law, **calc.parameters)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GranmodWarning)
        got = _computed(calc.compute(packing, fields=fields).result)
        want = _computed(fresh.compute(packing, fields=fields).result)
    assert got.keys() == want.keys()
    for name in want:
        np.testing.assert_allclose(got[name], want[name], rtol=1e-12, atol=1e-12, err_msg=name)
    return got


@pytest.mark.parametrize("method", ["uniform", "local", "discrete"])
def test_alternating_packings_and_laws(method):
    laws = [LinearContactLaw(1.0, 0.5), LinearContactLaw(2.0, 0.1)]
    calc = get_calculator(method, laws[0])
    seen = []
    for i in range(12):
        calc.law = laws[(i // 2) % 2]
        packing = hexagonal(2, 2) if i % 2 else square(2, 2)
        seen.append(_assert_same_as_fresh(calc, packing)["stiffness"][0, 0])
        del packing
        gc.collect()  # frees the packing: its id may be given to the next one
    # the alternation really changed the answer: two lattices x two laws
    assert len({round(float(c), 12) for c in seen}) == 4


def test_packing_changed_in_place_is_recomputed():
    calc = get_calculator("uniform", LinearContactLaw(1.0, 0.5))
    p = square(2, 2)
    c11 = calc.compute(p).stiffness_voigt[0, 0]
    p.positions[:, 0] *= 1.1  # stretch the cell along x, in place
    p.cell[0, 0] *= 1.1
    got = _assert_same_as_fresh(calc, p)
    # square lattice: C11 = Kn lx / ly
    np.testing.assert_allclose(calc.stiffness_voigt[0, 0], 1.1 * c11, rtol=1e-12)
    assert got["stiffness"].shape == (4, 4)


def test_law_and_parameters_changed_in_place_are_recomputed():
    law = LinearContactLaw(1.0, 0.5)
    calc = get_calculator("uniform", law)
    p = square(2, 2)
    c11 = calc.compute(p).stiffness_voigt[0, 0]
    law.kn[...] = 3.0  # in place
    _assert_same_as_fresh(calc, p)
    np.testing.assert_allclose(calc.stiffness_voigt[0, 0], 3.0 * c11, rtol=1e-12)
    calc = get_calculator("local", law)
    first = _computed(calc.compute(p).result)
    calc.parameters["relax_rotation"] = True
    _assert_same_as_fresh(calc, p)
    assert calc.result.attrs["parameters"] != ""
    assert '"relax_rotation": true' in (calc.result.attrs["parameters"])
    assert first.keys() <= _computed(calc.result).keys()


def test_equal_content_is_reused_and_request_is_part_of_the_key():
    calc = get_calculator("uniform", LinearContactLaw(1.0, 0.5))
    p = hexagonal(2, 2)
    ds = calc.compute(p).result
    assert calc.compute(p.replace()).result is ds  # equal content: the cached result
    no_fields = calc.compute(p, fields=False).result
    assert no_fields is not ds
    assert "mean_stress" not in no_fields
    assert "mean_stress" in ds


def test_fingerprint_by_content():
    a, b = hexagonal(2, 1), hexagonal(2, 1)
    assert a.fingerprint() == b.fingerprint()
    assert a.replace(gap_tolerance=0.1).fingerprint() != a.fingerprint()
    assert a.replace(attrs={"seed": 2}).fingerprint() != a.fingerprint()
    before = a.branch_vectors.copy()
    a.positions[0] += 0.01  # in place: the cached geometry is derived again
    assert a.fingerprint() != b.fingerprint()
    assert not np.allclose(a.branch_vectors, before)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_declares_what_it_implements(method):
    calc = get_calculator(method, LinearContactLaw(1.0, 0.5))
    assert "stiffness" in calc.implemented_properties
    assert set(calc.implemented_properties) <= {"stiffness", "fields"}


def test_request_outside_implemented_properties_is_refused(monkeypatch):
    calc = get_calculator("uniform", LinearContactLaw(1.0, 0.5))
    monkeypatch.setattr(type(calc), "implemented_properties", ("stiffness",))
    with pytest.raises(ParameterError, match=r"does not compute \['fields'\]"):
        calc.compute(square(1, 1))
    assert calc.compute(square(1, 1), fields=False).stiffness.shape == (4, 4)
