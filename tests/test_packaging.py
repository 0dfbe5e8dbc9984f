"""The distribution's top-level files: the license pyproject.toml declares, the citation
metadata (the software and the paper) and the changelog."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_license_file_is_the_mit_license_that_pyproject_declares():
    assert _pyproject()["project"]["license"] == "MIT"
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert re.search(r"^Copyright \(c\) 2026 the occmatch authors$", text, re.MULTILINE)
    assert "Permission is hereby granted, free of charge" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS"' in text


def test_citation_file_names_the_software_and_the_paper():
    text = (ROOT / "CITATION.cff").read_text()
    project = _pyproject()["project"]
    try:
        import yaml
    except ImportError:  # pragma: no cover - PyYAML comes with the docs extra
        for key in ("cff-version:", "title:", "authors:", "license: MIT", "preferred-citation:"):
            assert re.search(rf"^\s*{re.escape(key)}", text, re.MULTILINE), key
        assert f"version: {project['version']}" in text
        assert "Imitation learning with Sinkhorn Distances" in text
        return
    cff = yaml.safe_load(text)
    assert cff["cff-version"] == "1.2.0"
    assert cff["type"] == "software" and cff["title"] and cff["message"]
    assert cff["license"] == project["license"]
    assert str(cff["version"]) == project["version"]
    assert all(author.get("name") or author.get("family-names") for author in cff["authors"])
    paper = cff["preferred-citation"]
    # the title and authors as the paper's own source spells them
    assert paper["title"] == "Imitation learning with Sinkhorn Distances"
    assert [(a["given-names"], a["family-names"]) for a in paper["authors"]] == [
        ("Georgios", "Papagiannis"),
        ("Yunpeng", "Li"),
    ]
    assert paper["year"] == 2022 and "ECML PKDD 2022" in paper["collection-title"]


def test_changelog_follows_keep_a_changelog_with_an_unreleased_section():
    text = (ROOT / "CHANGELOG.md").read_text()
    assert text.startswith("# Changelog\n")
    assert "https://keepachangelog.com/" in text
    sections = re.findall(r"^## \[(.+?)\]", text, re.MULTILINE)
    assert sections and sections[0] == "Unreleased"
    assert re.search(r"^### (Added|Changed|Fixed)$", text, re.MULTILINE)
    for topic in ("fair-comparison protocol", "held-out pool", "bootstrap interval"):
        assert topic in text, topic
