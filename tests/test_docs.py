"""The documentation cannot drift from the code: generated tables, cited tests, links, the
command tables and the studies shown are current. Reads files only; nothing is simulated."""

import re
from pathlib import Path

import pytest
import typer
import yaml

from quadjax.analysis.datasets import metric_reference
from quadjax.config.scenario import key_reference

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# A test file cited with its path, optionally with a test (`tests/a/test_b.py::test_c`, or a
# prefix `::test_c_*`); a test of the last cited file (`::test_c`, or `test_c` in backticks).
CITATION = re.compile(
    r"(?P<path>(?<![\w/.-])(?:[\w.-]+/)*test_\w+\.py)(?:::(?P<name>test_\w+)(?P<star>\*?))?"
    r"|(?<![\w/.])::(?P<bare>test_\w+)(?P<bare_star>\*?)"
    r"|`(?P<tick>test_\w+)(?P<tick_star>\*?)`"
)
OTHER_TEST_PATH = re.compile(r"(?<![\w/.-])tests/[\w/.-]+?\.py\b")
LINK = re.compile(r"\]\(([^)\s]*)\)")


def test_key_and_metric_references_are_generated_from_the_declarations():
    page = (ROOT / "docs" / "keys.md").read_text()
    table = page[page.index("| key | default | meaning |") : page.index("\n## Metrics")]
    assert table == key_reference(), (
        "docs/keys.md is stale: regenerate its table with quadjax.config.scenario.key_reference()"
    )
    metrics = page[page.index("| metric | unit | meaning |") :]
    assert metrics == metric_reference(), (
        "docs/keys.md is stale: regenerate its metric table with "
        "quadjax.analysis.datasets.metric_reference()"
    )


def _defines(path: Path, name: str, prefix: bool) -> bool:
    end = "" if prefix else r"\("
    return re.search(rf"^\s*def {re.escape(name)}{end}", path.read_text(), re.M) is not None


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_cited_test_exists(page):
    """Every `tests/...py` path exists, every test named after it (`::test_x`, a following
    `::test_y`, or `test_z` in backticks) is defined in it, and test files are cited by path."""
    text = page.read_text()
    for path in OTHER_TEST_PATH.findall(text):
        assert (ROOT / path).is_file(), f"{page.name}: {path} does not exist"
    current = None
    for match in CITATION.finditer(text):
        if match["path"]:
            path = match["path"]
            assert path.startswith("tests/"), f"{page.name}: {path}: cite tests by their path"
            assert (ROOT / path).is_file(), f"{page.name}: {path} does not exist"
            current = ROOT / path
            name, prefix = match["name"], bool(match["star"])
        else:
            name = match["bare"] or match["tick"]
            prefix = bool(match["bare_star"] or match["tick_star"])
            assert current is not None, f"{page.name}: {name} cited before any test file"
        if name:
            where = current.relative_to(ROOT)
            assert _defines(current, name, prefix), f"{page.name}: {where}::{name} is not defined"


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return {_slug(h) for h in re.findall(r"^#{1,6} (.+)$", text, re.M)}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_linked_file_and_anchor_exists(page):
    for target in LINK.findall(page.read_text()):
        if target.startswith(("http://", "https://", "mailto:")):
            continue
        path, _, anchor = target.partition("#")
        linked = (page.parent / path) if path else page
        assert linked.exists(), f"{page.name}: {target}"
        if anchor and linked.suffix == ".md":
            assert anchor in _anchors(linked), f"{page.name}: {target}: no such heading"


def test_the_readme_lists_every_page_of_the_docs():
    readme = (ROOT / "README.md").read_text()
    index = readme[readme.index("## Documentation") :]
    for page in sorted((ROOT / "docs").glob("*.md")):
        row = re.search(rf"^\| \[docs/{page.name}\]\(docs/{page.name}\) \| (.+) \|$", index, re.M)
        assert row and row.group(1).strip(), f"README.md: docs/{page.name} missing from the index"


def test_the_command_table_lists_every_command_and_option():
    """docs/usage.md has a row for every command, and a row of its options table for every
    option of every command, naming the commands that take it."""
    from quadjax.cli import app

    usage = (ROOT / "docs" / "usage.md").read_text()
    rows = re.findall(r"^\| (`--(?:[^|\\]|\\.)*?) \| ([a-z, ]+) \| .+ \|$", usage, re.M)
    documented = {
        (option, command.strip())
        for options, commands in rows
        for option in re.findall(r"`(--[\w-]+)", options)
        for command in commands.split(",")
    }
    for name, command in typer.main.get_command(app).commands.items():
        assert re.search(rf"^\| `quadjax {name}[ `]", usage, re.M), (
            f"docs/usage.md: no row for {name}"
        )
        for param in command.params:
            for option in param.opts:
                if option.startswith("--") and option != "--help":
                    assert (option, name) in documented, f"docs/usage.md: quadjax {name} {option}"


def _yaml_blocks():
    for page in PAGES:
        for i, block in enumerate(re.findall(r"```yaml\n(.*?)```", page.read_text(), re.S)):
            yield pytest.param(block, id=f"{page.name}-{i}")


@pytest.mark.parametrize("block", list(_yaml_blocks()))
def test_every_yaml_example_validates(block, tmp_path, capsys):
    """Each YAML example is what `quadjax validate` accepts (a study, a tuning or a scenario
    file; a fragment of a study's keys validates as a study of its own)."""
    from quadjax.cli import validate

    assert isinstance(yaml.safe_load(block), dict)
    path = tmp_path / "example.yaml"
    path.write_text(block)
    try:
        validate(path, None)
    except (typer.Exit, SystemExit) as exc:
        pytest.fail(f"quadjax validate failed: {capsys.readouterr().err.strip()} ({exc})")
    assert ": ok: " in capsys.readouterr().out
