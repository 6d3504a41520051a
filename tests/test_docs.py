"""The documentation cannot drift from the code: generated tables and cited tests are current."""

import re
from pathlib import Path

import pytest

from quadjax.config.scenario import key_reference

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_key_reference_is_generated_from_the_schema():
    page = (ROOT / "docs" / "keys.md").read_text()
    table = page[page.index("| key | default | meaning |") :]
    assert table == key_reference(), (
        "docs/keys.md is stale: regenerate its table with quadjax.config.scenario.key_reference()"
    )


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_cited_test_exists(page):
    text = page.read_text()
    current = None
    for match in re.finditer(r"([\w/]+\.py)?::(test_\w+)(\*?)", text):
        current = match.group(1) or current
        assert current is not None, match.group(0)
        assert (ROOT / current).exists(), f"{page.name}: {current} (cite tests by their path)"
        source = (ROOT / current).read_text()
        name = match.group(2) if match.group(3) else f"{match.group(2)}("  # test_x_*: a prefix
        assert f"def {name}" in source, f"{page.name}: {current}::{match.group(2)}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_linked_file_exists(page):
    for target in re.findall(r"\]\(([^)#]+)\)", page.read_text()):
        if not target.startswith("http"):
            assert (page.parent / target).exists(), f"{page.name}: {target}"
