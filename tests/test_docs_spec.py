"""The specification is in the repository: docs/SPEC.md keeps the numbered sections that code,
tests and documentation cite ("docs/SPEC.md section 10"), every such citation names a section
that exists, and no file points outside the repository for it."""
from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SPEC = REPO / "docs" / "SPEC.md"
THIS = Path(__file__).resolve()

#: Directories that are not the project's own text (tool state, builds, vendored bundles).
SKIP_DIRS = {".git", ".venv", "venv", "__pycache__", ".pytest_cache", ".hypothesis", "build", "dist",
             "data", "out", "test-artifacts", "node_modules"}
SKIP_PATHS = ("web/static/vendor",)
TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".js", ".mjs", ".html", ".css", ".json", ".csv", ".cfg",
                 ".ini", ".sh", ".yml", ".yaml", ".lock", ""}

#: The sections whose numbers and headings are cited throughout the code (they never renumber).
CITED_SECTIONS = [str(n) for n in range(1, 13)] + ["12b"]

_HEADING = re.compile(r"^## (\d+[a-z]?)\. \S", re.M)
_SECTION = r"\d+[a-z]?"
_CITATION = re.compile(
    rf"docs/SPEC\.md,?\s+(?:(?:sections?|§)\s*)?({_SECTION}(?:\s*(?:-|–|,|and)\s*{_SECTION})*)")
#: A mention of the specification that does not name its place in the repository (a relative
#: Markdown link target inside docs/, "](SPEC.md)", is a path too).
_BARE = re.compile(r"(?<![\w/])(?<!\]\()SPEC\.md|(?<![\w/\"])SPEC (?:sections? )?\d")


def _files() -> list[Path]:
    """The project's text files (directories of tools, builds and vendored bundles pruned)."""
    out = []
    for root, dirs, names in os.walk(REPO):
        base = Path(root)
        dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS and not d.endswith(".egg-info")
                         and not (base / d).relative_to(REPO).as_posix().startswith(SKIP_PATHS))
        for name in sorted(names):
            path = base / name
            if path.suffix in TEXT_SUFFIXES and path.resolve() != THIS:
                out.append(path)
    return out


def _texts() -> dict[str, str]:
    texts = {}
    for path in _files():
        try:
            texts[path.relative_to(REPO).as_posix()] = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
    return texts


TEXTS = _texts()


def headings() -> list[str]:
    return _HEADING.findall(SPEC.read_text(encoding="utf-8"))


def _expand(group: str) -> list[str]:
    """'2-6' → 2..6, '9, 12' → 9, 12, '10 and 11' → 10, 11."""
    out = []
    for part in re.split(r"\s*(?:,|and)\s*", group.strip()):
        if not part:
            continue
        bounds = re.split(r"\s*[-–]\s*", part)
        if len(bounds) == 2 and bounds[0].isdigit() and bounds[1].isdigit():
            out += [str(n) for n in range(int(bounds[0]), int(bounds[1]) + 1)]
        else:
            out += bounds
    return out


def citations() -> list[tuple[str, int, str]]:
    """(file, line, section) of every "docs/SPEC.md section N" in the repository."""
    found = []
    for rel, text in TEXTS.items():
        for m in _CITATION.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            found += [(rel, line, s) for s in _expand(m.group(1))]
    return found


def test_spec_is_in_the_repository_with_its_cited_sections_in_order():
    assert SPEC.is_file()
    got = headings()
    assert len(got) == len(set(got)), f"a section number is used twice: {got}"
    assert [s for s in got if s in CITED_SECTIONS] == CITED_SECTIONS, got
    # New sections come after the cited ones: nothing is renumbered.
    assert got[:len(CITED_SECTIONS)] == CITED_SECTIONS, got


def test_spec_names_its_source_and_the_link_model():
    text = SPEC.read_text(encoding="utf-8")
    assert "Hsu & Fong 2001" in text
    assert "the link model (used by the calibrated plant, gain and checks)" in text.lower()


def test_the_citation_pattern_reads_ranges_and_lists():
    assert _expand("2-6") == ["2", "3", "4", "5", "6"]
    assert _expand("9, 12") == ["9", "12"] and _expand("10 and 11") == ["10", "11"]
    assert _expand("12b") == ["12b"]


def test_every_cited_section_exists():
    cited = citations()
    assert len(cited) >= 50, "the repository's citations of docs/SPEC.md were not found"
    present = set(headings())
    missing = [f"{rel}:{line} section {s}" for rel, line, s in cited if s not in present]
    assert not missing, "citations of sections docs/SPEC.md does not have:\n" + "\n".join(missing)




@pytest.mark.parametrize("needle", ["../" + "shared", "shared/" + "SPEC"])
def test_no_file_points_outside_the_repository(needle):
    found = []
    for rel, text in TEXTS.items():
        for m in re.finditer(re.escape(needle) + r"[\w./-]*", text):
            found.append(f"{rel}:{text.count(chr(10), 0, m.start()) + 1}: {m.group()}")
    assert not found, "paths outside the repository:\n" + "\n".join(found)


def test_every_mention_of_the_spec_names_docs_spec_md():
    found = []
    for rel, text in TEXTS.items():
        if rel == "docs/SPEC.md":
            continue
        for m in _BARE.finditer(text):
            found.append(f"{rel}:{text.count(chr(10), 0, m.start()) + 1}: {m.group()}")
    assert not found, "mentions of the specification without its path docs/SPEC.md:\n" + "\n".join(found)
