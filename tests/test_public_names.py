"""Public names removed or moved in an earlier round raise an error that names their
replacement (for one round after, ``CHANGELOG.md``), and ``dvr --version`` prints the
package's version."""

from __future__ import annotations

import importlib
import re
import tomllib
from pathlib import Path

import pytest

import dvr

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(dvr.RENAMED))
def test_a_removed_name_names_its_replacement(name):
    with pytest.raises(AttributeError, match=rf"dvr\.{name} was removed: use .*dvr\."):
        getattr(dvr, name)


@pytest.mark.parametrize("old", sorted(dvr.MOVED_MODULES))
def test_a_moved_module_names_where_it_went(old):
    with pytest.raises(ModuleNotFoundError, match=rf"{re.escape(old)} was moved: use "):
        importlib.import_module(old)
    new = dvr.MOVED_MODULES[old].split(" ")[0]
    assert importlib.import_module(new).__name__ == new  # the replacement exists


def test_every_replacement_is_in_the_changelog():
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    for old, new in dvr.MOVED_MODULES.items():
        assert f"`{old}`" in text and f"`{new.split(' ')[0]}`" in text, old
    for old in dvr.RENAMED:
        assert f"`dvr.{old}`" in text, old


def test_version_matches_pyproject_and_citation(capsys):
    from dvr.cli import main

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"dvr {version}"
    cff = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    assert re.search(rf"^version: \"?{re.escape(version)}\"?$", cff, re.M)
    assert re.search(r"^cff-version: 1\.2\.0$", cff, re.M)
    lic = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert "BSD 3-Clause License" in lic and "the dvr developers" in lic
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["license"] == "BSD-3-Clause"


def test_citation_is_valid_cff_1_2_0():
    yaml = pytest.importorskip("yaml")
    doc = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert doc["cff-version"] == "1.2.0"
    for key in ("message", "title", "authors"):  # what CFF 1.2.0 requires
        assert isinstance(doc[key], (str, list)) and doc[key], key
    assert all(isinstance(a, dict) and (a.get("name") or a.get("family-names")) for a in doc["authors"])
    assert doc["license"] == "BSD-3-Clause" and isinstance(doc["version"], str)
