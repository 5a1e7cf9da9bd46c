"""The repository stands on its own: no reference leaves it, and the documentation's links resolve.

- the README stays a front page (at most 200 lines; the details are in ``docs/``);
- no tracked file names a path beside the repository (the design notes it was written from are
  ``docs/``'s now) or one of this project's own issue numbers (code and docs say why, not which
  ticket asked); another project's issues may be cited by that project's name;
- every relative link of the README and of ``docs/`` points at a file of the repository, and an
  anchor at a heading of its target (GitHub's slugs).

The forbidden strings are built from pieces below, so that this file does not contain them.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_README_LINES = 200

#: a path beside the repository (the design notes' old home)
OUTSIDE = ".." + "/" + "shared"
#: the word issue or issues, then a number, with or without a "#" (any case; test_issue_pattern)
ISSUE = re.compile(r"\b" + "iss" + r"ues?\s*#?\d+", re.IGNORECASE)
#: other projects whose issues may be cited: that project's name (or "<name>'s") just before
OTHER_PROJECTS = ("pythonfmu", "fmpy", "libcosim", "filterpy", "dask", "numpy", "cpython")
_OTHER_BEFORE = re.compile(r"\b(?:" + "|".join(OTHER_PROJECTS) + r")(?:'s)?\s+\(?$", re.IGNORECASE)


def tracked_texts() -> list[tuple[str, str]]:
    """(path, text) of every tracked file that exists and is UTF-8 text."""
    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True,
                           text=True).stdout.split("\0")
    texts = []
    for name in filter(None, names):
        path = ROOT / name
        if not path.is_file():
            continue
        try:
            texts.append((name, path.read_text(encoding="utf-8")))
        except UnicodeDecodeError:
            continue  # binary
    return texts


def own_issue_references(text: str) -> list[str]:
    """The issue references in ``text`` not preceded by another project's name."""
    return [m.group(0) for m in ISSUE.finditer(text)
            if not _OTHER_BEFORE.search(text[max(0, m.start() - 40):m.start()])]


def test_issue_pattern() -> None:
    """The pattern catches this project's issues in their usual spellings and lets others' pass."""
    word = "iss" + "ue"
    for own in (f"{word} 6", f"({word} 14)", f"{word}s 14 and 15", f"{word.capitalize()} #7", f"the {word} 5 note"):
        assert own_issue_references(own), own
    for other in (f"pythonfmu {word} 123", f"fmpy's {word} #12", f"libcosim ({word} 9)",
                  "pythonfmu#123", "github.com/NTNU-IHB/PythonFMU/" + word + "s/123", f"the {word}'s equality"):
        assert not own_issue_references(other), other


def test_readme_is_short() -> None:
    lines = len(README.read_text(encoding="utf-8").splitlines())
    assert lines <= MAX_README_LINES, f"README.md has {lines} lines (at most {MAX_README_LINES}: move details to docs/)"


def test_no_path_outside_the_repository() -> None:
    hits = [f"{name}:{n}" for name, text in tracked_texts()
            for n, line in enumerate(text.splitlines(), start=1) if OUTSIDE in line]
    assert not hits, f"{OUTSIDE} in: " + ", ".join(hits)


def test_no_own_issue_numbers() -> None:
    hits = [f"{name}:{n}: {ref}" for name, text in tracked_texts()
            for n, line in enumerate(text.splitlines(), start=1) for ref in own_issue_references(line)]
    assert not hits, "this project's issue numbers in: " + "; ".join(hits)


# --- links -------------------------------------------------------------------------------------

_FENCE = re.compile(r"^ {0,3}(```|~~~)")
_INLINE_CODE = re.compile(r"(`+).+?\1")
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]"  # [text], one level of brackets inside
                   r"\(\s*(<[^>]*>|[^()\s]*(?:\([^()\s]*\)[^()\s]*)*)"  # (target, balanced parentheses
                   r"(?:\s+[\"'(].*?[\"')])?\s*\)")  # and an optional "title")
_REF_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)")
_HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
_HTML_ID = re.compile(r"""<a\s[^>]*(?:name|id)\s*=\s*["']([^"']+)["']""", re.IGNORECASE)


def _prose_lines(text: str) -> list[str]:
    """The lines of a Markdown text outside fenced code blocks, inline code spans blanked."""
    lines, fenced = [], False
    for line in text.splitlines():
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            lines.append(_INLINE_CODE.sub("", line))
    return lines


def links(text: str) -> list[str]:
    """The targets of the inline links, images and reference definitions of a Markdown text."""
    found = []
    for line in _prose_lines(text):
        definition = _REF_DEF.match(line)
        if definition:
            found.append(definition.group(1))
        found += [m.group(1) for m in _LINK.finditer(line)]
    return [t[1:-1] if t.startswith("<") else t for t in found]


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: its text lowercased, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text only
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors(text: str) -> set[str]:
    """The anchors of a Markdown text: its headings' slugs (repeats numbered) and HTML ids."""
    found, seen = set(), {}
    fenced = False
    for line in text.splitlines():
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if fenced:
            continue
        found.update(_HTML_ID.findall(line))
        heading = _HEADING.match(line)
        if heading:
            base = slug(heading.group(2))
            n = seen.get(base, 0)
            seen[base] = n + 1
            found.add(base if n == 0 else f"{base}-{n}")
    return found


def test_slug() -> None:
    assert slug("The `make bench` table (2026-12-17)") == "the-make-bench-table-2026-12-17"
    assert slug("DR, DO & fusion: what they are") == "dr-do--fusion-what-they-are"
    assert slug("See [the method](method.md)") == "see-the-method"
    assert anchors("# A\n## A\n```\n# not a heading\n```\n") == {"a", "a-1"}


def test_links_parse() -> None:
    text = ("[a](docs/x.md) ![i](img/p.png \"title\") [b](y.md#sec) [w](https://e.org) `[c](no.md)`\n"
            "```\n[d](no.md)\n```\n[ref]: z.md\n")
    assert links(text) == ["docs/x.md", "img/p.png", "y.md#sec", "https://e.org", "z.md"]


def _documents() -> list[Path]:
    return [README, *sorted((ROOT / "docs").rglob("*.md"))]


@pytest.mark.parametrize("doc", _documents(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(doc: Path) -> None:
    text = doc.read_text(encoding="utf-8")
    broken = []
    for target in links(text):
        if re.match(r"^(https?:|mailto:)", target, re.IGNORECASE):
            continue
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):
            broken.append(f"{target} (not http(s), mailto or a relative path)")
            continue
        path_part, _, anchor = target.partition("#")
        path = (doc.parent / unquote(path_part)).resolve() if path_part else doc
        if not path.is_relative_to(ROOT):
            broken.append(f"{target} (outside the repository)")
        elif not path.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and path.suffix == ".md" and path.is_file():
            if unquote(anchor).lower() not in anchors(path.read_text(encoding="utf-8")):
                broken.append(f"{target} (no heading #{anchor} in {path.relative_to(ROOT).as_posix()})")
    assert not broken, f"{doc.relative_to(ROOT).as_posix()}: broken links: " + "; ".join(broken)
