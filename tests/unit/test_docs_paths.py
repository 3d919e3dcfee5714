"""The docs cite only what the repo holds: every path, link, anchor and `file.py::test` in README.md
and docs/*.md exists, and every path a module docstring cites; every docs page is linked from the
README, and the README stays a short guide."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# Top-level folders of the repo: a word starting with one of them is a cited path.
ROOTS = (".ci", "benchmarks", "config", "docs", "drivers", "groundstation", "tests", "tools")
ROOTED = re.compile(r"(?<![\w./:<>-])((?:" + "|".join(re.escape(r) for r in ROOTS) + r")/[\w./-]*)")
EXT = "py|md|proto"  # sources and docs; a .json or .png is as often a run's output as a repo file
ANY_FILE = re.compile(r"(?<![\w./:-])([\w.-]+(?:/[\w.-]+)+\.(?:" + EXT + r"))\b")
TEST_ID = re.compile(r"((?:[\w.-]+/)*test_\w+\.py)::(\w+)")
LINK = re.compile(r"\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#{1,6} (.+)$", re.M)
PLACEHOLDER = re.compile(r"(?:^|/)[A-Z]{2,}(?:\.\w+)?(?:/|$)")  # config/scenarios/NAME.yaml


def cited_paths(text: str) -> set[str]:
    """Repo paths a text cites: rooted words (config/..., groundstation/...) and any slash-separated
    file name (.py, .md, .proto); trailing punctuation is not part of the path, and a NAME in
    capitals or a `...` is a placeholder, not a file."""
    found = {m.rstrip(".,;") for m in ROOTED.findall(text)} | set(ANY_FILE.findall(text))
    return {p for p in found if not PLACEHOLDER.search(p) and "..." not in p}


def slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    return {slug(h) for h in HEADING.findall(page.read_text())}


def missing_paths(text: str, here: Path = ROOT) -> list[str]:
    """Cited paths that exist neither from the repo's root nor from the citing page's folder."""
    return sorted(p for p in cited_paths(text) if not (ROOT / p).exists() and not (here / p).exists())


def page_id(page: Path) -> str:
    return str(page.relative_to(ROOT))


def test_the_extractor_finds_rooted_paths_and_file_names_and_flags_what_is_missing():
    text = (
        "see `groundstation/core/safety.py: limit_setpoints`, drivers/rosbridge/, "
        "cflib/crazyflie/__init__.py and groundstation/core/nothing_here.py, not runs/x/summary.json "
        "nor config/scenarios/NAME.yaml, runs/.../bench.json; but shared/notes.md."
    )
    assert cited_paths(text) == {
        "groundstation/core/safety.py",
        "drivers/rosbridge/",
        "cflib/crazyflie/__init__.py",
        "groundstation/core/nothing_here.py",
        "shared/notes.md",
    }
    assert missing_paths(text) == [
        "cflib/crazyflie/__init__.py",
        "groundstation/core/nothing_here.py",
        "shared/notes.md",
    ]


def test_slugs_follow_githubs_anchor_rule():
    assert slug("Closing the loop: `reference` (default) vs `measured`") == (
        "closing-the-loop-reference-default-vs-measured"
    )
    assert slug("Where the paper's guarantee can weaken") == "where-the-papers-guarantee-can-weaken"


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_every_path_a_page_cites_exists_in_the_repo(page):
    assert missing_paths(page.read_text(), page.parent) == []


MODULES = sorted(
    f
    for folder in ("groundstation", "drivers", "tools")
    for f in (ROOT / folder).rglob("*.py")
    if not f.name.endswith("_pb2.py")
)


def test_every_path_a_module_docstring_cites_exists_in_the_repo():
    missing = {
        page_id(f): m for f in MODULES if (m := missing_paths(ast.get_docstring(ast.parse(f.read_text())) or ""))
    }
    assert missing == {}


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_every_cited_test_exists_in_its_file(page):
    for path, name in TEST_ID.findall(page.read_text()):
        # A bare file name (the fault matrix's test column) is looked for under tests/.
        files = [ROOT / path] if "/" in path else list((ROOT / "tests").rglob(path))
        defines = [f for f in files if f.exists() and re.search(rf"^\s*def {name}\(", f.read_text(), re.M)]
        assert defines, f"{page_id(page)} cites {path}::{name}"


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_every_relative_link_and_anchor_resolves(page):
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+://|mailto:", target):
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        assert dest.exists(), f"{page_id(page)} links to {target}"
        if anchor:
            assert anchor in anchors(dest), f"{page_id(page)} links to {target}: no such heading"


def test_every_docs_page_is_linked_from_the_readme():
    readme = (ROOT / "README.md").read_text()
    linked = {(ROOT / t.partition("#")[0]).resolve() for t in LINK.findall(readme)}
    assert [p.name for p in PAGES[1:] if p.resolve() not in linked] == []


def test_the_layout_in_the_readme_names_only_folders_the_repo_has():
    block = re.search(r"## Layout\n+```\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    parent = None
    for line in block.splitlines():
        m = re.match(r"^( {0,2})([\w.-]+)/ ", line + " ")
        if not m:
            continue
        if m.group(1):
            assert (ROOT / parent / m.group(2)).is_dir(), f"{parent}/{m.group(2)}"
        else:
            parent = m.group(2)
            assert (ROOT / parent).is_dir(), parent


def test_the_readme_stays_a_short_users_guide():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 250
