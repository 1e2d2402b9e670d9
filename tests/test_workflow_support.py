"""The workflow's own helpers (workflow/scripts/workflow_support.py) and the code fingerprints.

In-process and fast; the rerun behaviour they produce in Snakemake is in test_workflow.py.
"""

from __future__ import annotations

import shutil
import sys

import jsonschema
import pytest
import yaml

from granmod.study.provenance import code_fingerprint, module_closure
from workflow_fixtures import ROOT

sys.path.insert(0, str(ROOT / "workflow" / "scripts"))
import workflow_support as ws


@pytest.fixture(scope="module")
def schema():
    return yaml.safe_load((ROOT / "config" / "schema.yaml").read_text())


def _config():
    return yaml.safe_load((ROOT / "config" / "config.yaml").read_text())


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda c: c["figures"].update(colour="red"), "figures.colour"),
        (lambda c: c["studies"]["paper"]["grid"].update(seeds="one"), "studies.paper.grid.seeds"),
        (
            lambda c: c["studies"]["paper"]["defaults"]["law"].update(kn=-1750),
            "studies.paper.defaults.law.kn",
        ),
        (lambda c: c["studies"]["paper"]["grid"].update(ks_kn=[]), "studies.paper.grid.ks_kn"),
        (
            lambda c: c["studies"]["paper"]["scenes"]["A"].update(packing={}),
            "studies.paper.scenes.A.packing",
        ),
        (
            lambda c: c["studies"]["paper"]["scenes"]["A"].update(
                packing={"preset": "A", "overrides": {"dmi": 3}}
            ),
            "studies.paper.scenes.A.packing.overrides",
        ),
    ],
)
def test_config_error_message_names_the_key(schema, edit, key):
    cfg = _config()
    edit(cfg)
    with pytest.raises(jsonschema.ValidationError) as info:
        jsonschema.validate(cfg, schema, cls=jsonschema.Draft202012Validator)
    assert ws.config_error_message(info.value).startswith(f"config error at {key}")


def test_script_params_drop_the_fingerprint():
    fp = ws.rule_fingerprint("packing.py")
    params = {ws.SOURCE_PARAM: fp, "scene": "A"}
    assert ws.script_params(params) == {"scene": "A"}


def test_each_rule_depends_on_its_own_code():
    scripts = ROOT / "workflow" / "scripts"
    packing = module_closure(scripts / "packing.py")
    solve = module_closure(scripts / "solve.py")
    assert "granmod.generate" in packing
    # a pressure packing minimises the Hertz energy of granmod.laws: the packings depend on
    # the law's module, not on the methods'
    assert "granmod.laws" in packing
    assert not [m for m in packing if m.startswith("granmod.calculators")]
    # the methods are imported on demand by name: their modules still count
    for m in ("discrete", "estimates", "selfconsistent"):
        assert f"granmod.calculators.{m}" in solve
    assert "granmod.laws" in solve
    assert "granmod.generate" not in solve


@pytest.fixture
def copy_of_granmod(tmp_path):
    root = tmp_path / "granmod"
    shutil.copytree(ROOT / "src" / "granmod", root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _fp(script, root):
    return code_fingerprint(ROOT / "workflow" / "scripts" / script, root)


def test_fingerprints_ignore_comments_and_docstrings(copy_of_granmod):
    root = copy_of_granmod
    before = {s: _fp(s, root) for s in ("packing.py", "solve.py")}
    laws = root / "laws.py"
    text = laws.read_text()
    laws.write_text('"""Another module docstring."""\n# a comment\n' + text.split('"""', 2)[2])
    code_fingerprint.cache_clear()
    assert {s: _fp(s, root) for s in before} == before


def test_fingerprints_follow_code_changes_of_the_rule_only(copy_of_granmod):
    root = copy_of_granmod
    before = {s: _fp(s, root) for s in ("packing.py", "solve.py")}
    base = root / "calculators" / "base.py"
    base.write_text(base.read_text() + "\n_EDITED = 1\n")
    code_fingerprint.cache_clear()
    after = {s: _fp(s, root) for s in before}
    assert after["packing.py"] == before["packing.py"]
    assert after["solve.py"] != before["solve.py"]
    gen = root / "generate.py"
    gen.write_text(gen.read_text() + "\n_EDITED = 1\n")
    code_fingerprint.cache_clear()
    assert _fp("packing.py", root) != before["packing.py"]


def test_module_closure_names_a_missing_module(tmp_path):
    with pytest.raises(ValueError, match=r"granmod\.nothere"):
        module_closure(["granmod.nothere"])


def test_schema_allows_every_method_the_readme_names(schema):
    cfg = _config()
    cfg["studies"]["paper"]["defaults"]["methods"] = ["discrete", "cluster", "krylov"]
    jsonschema.validate(cfg, schema, cls=jsonschema.Draft202012Validator)
