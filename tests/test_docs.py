"""The README stays a front door and every guide behind it is one working link away.

The README is short (what tdec is, the two commands, three paths, the claims, the models, links);
everything else lives in the guides under docs/. These tests keep it that way: the README's length,
every relative link and anchor in the documents, every guide linked from the README and the index,
every figure in a guide with the command that made it beside it, and every repository path a document
or a test names (in backticks or in a code block: results/, scripts/, docs/, tests/) present, so that a
moved folder or script cannot leave a stale path behind.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
README_MAX_LINES = 260
GUIDES = ("ros_graph.md", "ros_reference.md", "robot_stack.md", "algorithms.md", "scenarios.md", "reproducing.md",
          "results_A.md", "results_B.md", "results_C.md", "performance.md", "architecture.md")
# The results guides open with their answer and the graph's guide with how to run it; the path to a result lives
# in docs/experiments/ and the graph's details in its reference, so each of these stays a report.
REPORTS, REPORT_MAX_LINES = ("results_A.md", "results_B.md", "results_C.md", "ros_graph.md"), 260
DOCUMENTS = sorted([README, *(ROOT / "results").rglob("README.md"), *(ROOT / "docs").rglob("*.md")])
TESTS = sorted(p for folder in ("tests", "tdec_policy/test", "tdec_sim/test") for p in (ROOT / folder).glob("*.py")
               if p.name != "test_docs.py")  # this file's paths are fixtures
PATH_ROOTS = ("results/", "scripts/", "docs/", "tests/")
# A placeholder in a named path: ALGO, SIM, NAME, W (a world), seed_K, <...>, or an ellipsis.
PLACEHOLDER = re.compile(r"(^|/)(ALGO|SIM|NAME|W|K|N)(/|$)|seed_K|<|\.\.\.")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")
# A figure's command sits in the lines just above it (a code block) or just below it (a caption).
COMMAND_BEFORE, COMMAND_AFTER = 12, 3


def prose_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of the lines outside fenced code blocks."""
    lines, fenced = [], False
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced:
            lines.append((number, line))
    return lines


def anchors(path: Path) -> set[str]:
    """The anchors GitHub gives the headings of a Markdown file (repeats get -1, -2, ...)."""
    seen: Counter[str] = Counter()
    found = set()
    for _, line in prose_lines(path):
        if match := re.match(r"#{1,6} (.+)", line):
            slug = re.sub(r"[^\w\- ]", "", match.group(1).strip().lower()).replace(" ", "-")
            found.add(slug if not seen[slug] else f"{slug}-{seen[slug]}")
            seen[slug] += 1
    return found


def relative_links(path: Path) -> list[tuple[int, str]]:
    return [(number, target) for number, line in prose_lines(path) for target in LINK.findall(line)
            if not re.match(r"[a-z]+:", target)]


def test_the_readme_is_a_front_door_of_at_most_260_lines() -> None:
    lines = len(README.read_text().splitlines())
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines: move sections into a guide under docs/"


@pytest.mark.parametrize("name", REPORTS)
def test_a_results_guide_is_a_report_of_at_most_260_lines_that_opens_with_its_answer(name: str) -> None:
    text = (ROOT / "docs" / name).read_text()
    lines = len(text.splitlines())
    assert lines <= REPORT_MAX_LINES, f"docs/{name} has {lines} lines: move the path to a result into docs/experiments/"
    if name.startswith("results_"):
        headings = re.findall(r"^## (.+)$", text, flags=re.MULTILINE)
        assert headings[:2] == [f"What works on {name[8]}", f"The paper's claims on {name[8]}"], headings[:3]


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_to_an_existing_file_and_heading(document: Path) -> None:
    broken = []
    for number, target in relative_links(document):
        file, _, anchor = target.partition("#")
        resolved = (document.parent / file).resolve() if file else document
        if not resolved.exists():
            broken.append(f"line {number}: {target} (no file {resolved})")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            broken.append(f"line {number}: {target} (no heading #{anchor} in {resolved.name})")
    assert not broken, "\n".join(broken)


def linked_files(document: Path) -> set[Path]:
    return {(document.parent / target.partition("#")[0]).resolve()
            for _, target in relative_links(document) if target.partition("#")[0]}


def test_every_guide_is_linked_from_the_readme_and_the_index() -> None:
    guides = {(ROOT / "docs" / name).resolve() for name in GUIDES}
    assert all(guide.exists() for guide in guides), sorted(str(g) for g in guides if not g.exists())
    assert not guides - linked_files(README), "not linked from README.md"
    assert not guides - linked_files(ROOT / "docs" / "README.md"), "not linked from docs/README.md"


def test_every_document_under_docs_is_reachable_from_the_index() -> None:
    index = ROOT / "docs" / "README.md"
    orphans = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md")
                     if p != index and p.resolve() not in linked_files(index))
    assert not orphans, f"link these from docs/README.md (or place their text in a guide): {orphans}"


def figures_without_their_command(guide: Path, root: Path = ROOT) -> list[str]:
    """The images of a guide with no `tdec ... --out` of them (the file or its folder) close by."""
    lines = guide.read_text().splitlines()
    missing = []
    for i, line in enumerate(lines):
        for target in IMAGE.findall(line):
            near = lines[max(0, i - COMMAND_BEFORE):i + 1 + COMMAND_AFTER]
            outs = [m.group(1) for text in near if re.match(r"\s*\(?`?(tdec |python scripts/)", text)
                    for m in re.finditer(r"--out ([^\s`)]+)", text)]
            figure = (guide.parent / target).resolve().relative_to(root.resolve()).as_posix()
            if not any(figure == out or figure.startswith(out.rstrip("/") + "/") for out in outs):
                missing.append(f"{target}: no `tdec ... --out` of it within {COMMAND_BEFORE} lines above or "
                               f"{COMMAND_AFTER} below (found --out {outs})")
    return missing


@pytest.mark.parametrize("guide", sorted((ROOT / "docs").rglob("*.md")), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_figure_keeps_the_command_that_made_it_beside_it(guide: Path) -> None:
    missing = figures_without_their_command(guide)
    assert not missing, "\n".join(missing)


def expand_braces(path: str) -> list[str]:
    """``a/{1,2}/b`` as ``a/1/b`` and ``a/2/b`` (a brace without a comma is a placeholder, kept)."""
    match = re.search(r"\{([^{}]*,[^{}]*)\}", path)
    if not match:
        return [path]
    return [x for alt in match.group(1).split(",")
            for x in expand_braces(path[:match.start()] + alt + path[match.end():])]


def named_paths(document: Path) -> list[tuple[int, str]]:
    """(line, path) of each repository path the document names in backticks or in a code block."""
    found, fenced = [], False
    for number, line in enumerate(document.read_text().splitlines(), start=1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        for span in [line] if fenced else re.findall(r"`([^`]+)`", line):
            for word in re.split(r"[\s=]+", span):
                word = word.strip("'\"(),;:").rstrip(".").partition("::")[0]
                if word.startswith(PATH_ROOTS) and not PLACEHOLDER.search(word) and not re.search(r"\{[^{},]*\}", word):
                    found.extend((number, path) for path in expand_braces(word))
    return found


def missing(paths: list[tuple[int, str]], root: Path = ROOT) -> list[str]:
    return [f"line {n}: {p}" for n, p in paths
            if not (any(root.glob(p)) if "*" in p else (root / p).exists())]


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_path_a_document_names_exists(document: Path) -> None:
    absent = missing(named_paths(document))
    assert not absent, "\n".join(absent)


def paths_in_code(test: Path) -> list[tuple[int, str]]:
    """Paths into the repository a test file spells out: "results/..." or "scripts/..." literals and "results" /
    "x" / ... chains, on lines that start from the repository (ROOT, REPO, RESULTS, parents[...], __file__);
    elsewhere such a path is a fixture under tmp_path or a path meant to be missing."""
    found = []
    for number, line in enumerate(test.read_text().splitlines(), start=1):
        if not re.search(r"\b(ROOT|REPO|RESULTS)\b|parents\[|__file__", line):
            continue
        for chain in re.finditer(r'"(results|scripts)"((?: / "[^"{}]+")+)', line):
            found.append((number, "/".join([chain.group(1), *re.findall(r'"([^"]+)"', chain.group(2))])))
        found.extend((number, m) for m in re.findall(r'"((?:results|scripts)/[\w./-]+)"', line))
    return found


@pytest.mark.parametrize("test", TESTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_path_a_test_spells_out_exists(test: Path) -> None:
    absent = missing(paths_in_code(test))
    assert not absent, "\n".join(absent)


def test_the_path_check_would_catch_a_moved_folder(tmp_path: Path) -> None:
    (tmp_path / "results" / "paper" / "B").mkdir(parents=True)
    guide = tmp_path / "guide.md"
    guide.write_text("`results/paper/B` and `results/B/madpg_tdec/seed_{1,2}/best.pt`, `results/ALGO/x`\n"
                     "```bash\npython scripts/gone.py results/paper/B\n```\n")
    assert missing(named_paths(guide), root=tmp_path) == [
        "line 1: results/B/madpg_tdec/seed_1/best.pt", "line 1: results/B/madpg_tdec/seed_2/best.pt",
        "line 3: scripts/gone.py"]


def test_the_figure_check_would_catch_a_figure_beside_another_figures_command(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    guide = tmp_path / "docs" / "guide.md"
    guide.write_text("```bash\ntdec reproduce --sim A --out results/A\n```\n\n![A](../results/A/curves.png)\n\n"
                     "![B](../results/B/curves.png)\n\n(`tdec plot results/C --out results/C/c.png`)\n")
    assert figures_without_their_command(guide, root=tmp_path) == [
        "../results/B/curves.png: no `tdec ... --out` of it within 12 lines above or 3 below "
        "(found --out ['results/A', 'results/C/c.png'])"]
