"""Method options: declared types and ranges, parsed from Python values and command-line texts."""

from __future__ import annotations

import json

import pytest

from granmod import io as gio
from granmod.calculators import METHODS, get_calculator
from granmod.calculators.options import FRACTION, Option, parse_options
from granmod.cli import main
from granmod.errors import ParameterError
from granmod.lattices import hexagonal
from granmod.laws import LinearContactLaw

LAW = LinearContactLaw(1.0, 0.5)


@pytest.mark.parametrize("text", ["False", "false", "FALSE", "no", "No", "off", "OFF", "0"])
def test_false_texts_are_false(text):
    assert get_calculator("local", LAW, relax_rotation=text).parameters["relax_rotation"] is False


@pytest.mark.parametrize("text", ["True", "true", "yes", "ON", "1", " on "])
def test_true_texts_are_true(text):
    assert get_calculator("local", LAW, relax_rotation=text).parameters["relax_rotation"] is True


@pytest.mark.parametrize(
    ("method", "option", "value", "accepted"),
    [
        ("local", "relax_rotation", "maybe", "true or false"),
        ("local", "relax_rotation", 2, "true or false"),
        ("cluster", "k", "true", "an integer >= 0"),
        ("cluster", "k", True, "an integer >= 0"),
        ("cluster", "k", "abc", "an integer >= 0"),
        ("cluster", "k", "1.5", "an integer >= 0"),
        ("cluster", "k", -1, "an integer >= 0"),
        ("sc", "tol", "small", "a number in (0, 1)"),
        ("sc", "tol", "0", "a number in (0, 1)"),
        ("sc", "tol", "nan", "a number in (0, 1)"),
        ("sc", "tol", True, "a number in (0, 1)"),
        ("sc", "max_iter", "0", "an integer >= 1"),
        ("sc", "acceleration", "fast", "one of 'anderson', 'none'"),
        ("sc", "semi_axes", "1,-2", "a list of positive numbers"),
        ("sc", "n_quad", "1", "an integer >= 2 or none"),
        ("discrete", "solver", "cholmod", "one of 'auto', 'dense', 'pardiso'"),
        ("discrete", "tether", "1", "a number in (0, 1)"),
        ("cluster", "tether", "1e-3", "a number in (0, 0.0001]"),
        ("uniform", "cell_volume", "voronoi", "one of 'paper', 'laguerre'"),
    ],
)
def test_bad_values_name_option_value_and_what_is_accepted(method, option, value, accepted):
    with pytest.raises(ParameterError) as info:
        get_calculator(method, LAW, **{option: value})
    msg = str(info.value)
    assert f"option {option}={value!r} is not accepted" in msg
    assert f"expected {accepted}" in msg


def test_texts_become_the_declared_types():
    calc = get_calculator(
        "sc", LAW, tol="1e-8", max_iter="50", semi_axes="1,2", n_quad="none", acceleration="none"
    )
    prm = calc.parameters
    assert prm["tol"] == 1e-8
    assert isinstance(prm["tol"], float)
    assert prm["max_iter"] == 50
    assert isinstance(prm["max_iter"], int)
    assert prm["semi_axes"] == [1.0, 2.0]
    assert prm["n_quad"] is None
    assert get_calculator("sc", LAW, semi_axes="[1, 3]").parameters["semi_axes"] == [1.0, 3.0]
    assert get_calculator("cluster", LAW, k="2", form="null").parameters["k"] == 2
    assert get_calculator("cluster", LAW, k=2.0).parameters["k"] == 2


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_option_is_declared_and_its_default_accepted(method):
    cls = type(get_calculator(method, LAW))
    assert set(cls.option_specs) == set(cls.default_parameters)
    assert parse_options(method, cls.option_specs, cls.default_parameters) == (
        cls.default_parameters
    )


def test_a_new_method_declares_its_options_the_same_way():
    krylov_like = {
        "rtol": FRACTION,
        "iterations": Option.integer(low=0),
        "preconditioner": Option.choice("jacobi", "cholesky", "none"),
        "max_iter": Option.integer(low=1),
    }
    got = parse_options(
        "krylov", krylov_like, {"rtol": "1e-6", "iterations": "0", "preconditioner": "jacobi"}
    )
    assert got == {"rtol": 1e-6, "iterations": 0, "preconditioner": "jacobi"}
    with pytest.raises(ParameterError, match=r"option max_iter='0' .* an integer >= 1"):
        parse_options("krylov", krylov_like, {"max_iter": "0"})
    with pytest.raises(ParameterError, match=r"unknown option\(s\) \['tol'\] for method 'krylov'"):
        parse_options("krylov", krylov_like, {"tol": "1"})


def test_cli_option_false_is_false_and_bad_values_are_one_line(capsys, tmp_path):
    path = gio.write_packing(hexagonal(2, 2), tmp_path / "p.nc")
    base = ["moduli", str(path), "--method", "local", "--kn", "1", "--ks-kn", "0.5", "--json"]
    recorded = {}
    for text in ("False", "no", "off", "FALSE", "true"):
        out = tmp_path / f"r-{text}.nc"
        assert main([*base, "--option", f"relax_rotation={text}", "-o", str(out)]) == 0
        capsys.readouterr()
        recorded[text] = json.loads(gio.read_result(out).attrs["parameters"])["relax_rotation"]
    assert recorded == {"False": False, "no": False, "off": False, "FALSE": False, "true": True}
    for option, value in (("relax_rotation", "maybe"), ("pinv_rtol", "small")):
        assert main([*base, "--option", f"{option}={value}"]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1
        assert err[0].startswith(f"granmod: error: option {option}='{value}' is not accepted")
        assert "unexpected" not in err[0]
