"""The README and docs/: every relative link resolves (file and anchor), the README stays a short
user's guide that holds the two quick-start commands CI and a new user run, its Python example
runs, the benchmark pages stay short, and the docs describe the present (no issue numbers: the
history is CHANGELOG.md's)."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import unicodedata
from pathlib import Path

import pytest

from .conftest import ROOT

README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
BENCHMARKS = ROOT / "docs" / "benchmarks.md"
BENCHMARK_PAGES = sorted((ROOT / "docs" / "benchmarks").glob("*.md"))
PAGES = [README, *DOCS, *BENCHMARK_PAGES]
BENCHMARK_PAGE_LINES = 300
# What the issue-number grep (an issue's number after "issue " and a hash, or a hash and 9 or 10-29)
# must not find in README.md, docs and MODEL.md. The hash is written as chr(35) here, so that the
# same grep over the tests finds nothing in this file either.
H = chr(35)
ISSUE_NUMBER = re.compile(rf"issue {H}|{H}1[0-9]\b|{H}2[0-9]\b|{H}9\b")
PLAN = "bash tools/setup.sh && .venv/bin/torchagent plan scenes/paper_sharp.yaml -o runs/sharp.npz"
SUITE = "bash tools/setup.sh && .venv/bin/python -m pytest -q"
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, inline code marks and punctuation dropped (but
    ``-`` and ``_``), each space a ``-``."""
    text = unicodedata.normalize("NFKC", heading).strip().lower()
    return "".join(c for c in text if c.isalnum() or c in " -_").replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Every heading's anchor in ``page`` (a repeated heading gets ``-1``, ``-2``, ... as on GitHub)."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", page.read_text()).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            base = slug(m.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(page: Path) -> list[str]:
    """The targets of the page's Markdown links, outside code blocks and inline code."""
    text = re.sub(r"`[^`\n]*`", "", FENCE.sub("", page.read_text()))
    return LINK.findall(text)


def test_the_slug_is_githubs():
    assert slug("8. What the paper leaves for later, and how it is built here") == \
        "8-what-the-paper-leaves-for-later-and-how-it-is-built-here"
    assert slug("Live: play --live") == "live-play---live"
    assert slug("4. Forces from the water (eq. 6-12)") == "4-forces-from-the-water-eq-6-12"


def test_a_broken_link_is_found(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("# Top\n[ok](#top) [gone](missing.md) [no anchor](#nowhere)\n```\n[in code](x.md)\n```\n")
    assert links(page) == ["#top", "missing.md", "#nowhere"]
    assert anchors(page) == {"top"}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page):
    bad = []
    for target in links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{target}: no file {dest}")
        elif anchor and (dest.suffix != ".md" or anchor not in anchors(dest)):
            bad.append(f"{target}: no heading #{anchor} in {dest.name}")
    assert not bad, f"{page.name}: " + "; ".join(bad)


def test_the_readme_is_a_short_guide_with_the_quick_start_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    blocks = re.findall(r"```bash\n(.*?)```", text, re.S)
    assert [PLAN] in [b.strip().splitlines() for b in blocks], "the quick start's plan command, alone in its block"
    assert [SUITE] in [b.strip().splitlines() for b in blocks], "the quick start's test command, alone in its block"
    assert (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1] == SUITE  # what CI runs


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(README.parent / t.partition("#")[0]).resolve() for t in links(README)}
    assert {p.resolve() for p in DOCS} <= linked
    assert (ROOT / "MODEL.md").resolve() in linked


def test_every_benchmark_page_is_listed_in_the_index():
    assert BENCHMARK_PAGES, "docs/benchmarks/ holds the benchmark pages"
    linked = {(BENCHMARKS.parent / t.partition("#")[0]).resolve() for t in links(BENCHMARKS)}
    assert {p.resolve() for p in BENCHMARK_PAGES} <= linked
    assert len(BENCHMARKS.read_text().splitlines()) <= 60, "docs/benchmarks.md is a short index"


@pytest.mark.parametrize("page", BENCHMARK_PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_benchmark_page_is_short(page):
    lines = len(page.read_text().splitlines())
    assert lines <= BENCHMARK_PAGE_LINES, f"{page.name}: {lines} lines; split it by topic"


def issue_numbers(paths) -> list[str]:
    """``file:line: text`` for every line of the text files under ``paths`` (files or folders)
    that names an issue by number, as the grep of the docs' rule finds them."""
    found = []
    for path in paths:
        for file in sorted(path.rglob("*")) if path.is_dir() else [path]:
            try:
                text = file.read_text()
            except (UnicodeDecodeError, IsADirectoryError):
                continue  # binary files, as grep -I skips them
            found += [f"{file.relative_to(path.parent)}:{n}: {line.strip()}"
                      for n, line in enumerate(text.splitlines(), 1) if ISSUE_NUMBER.search(line)]
    return found


def test_an_issue_number_is_found(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "adaptive.md").write_text(f"# Adaptive\nThe filter (issue {H}12).\nSee {H}9, not {H}3 or {H}100.\n")
    (docs / "fine.md").write_text("# Fine\n[a heading](#8-what-the-paper-leaves) and section 4.1 (#41-water)\n")
    (docs / "image.png").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe issue " + H.encode() + b"12")
    assert issue_numbers([docs]) == [f"docs/adaptive.md:2: The filter (issue {H}12).",
                                     f"docs/adaptive.md:3: See {H}9, not {H}3 or {H}100."]


def test_the_docs_name_no_issue_numbers():
    """The docs describe the present; what changed, and when, is CHANGELOG.md's."""
    found = issue_numbers([README, ROOT / "docs", ROOT / "MODEL.md"])
    assert not found, "issue numbers (history belongs in CHANGELOG.md):\n" + "\n".join(found)


def test_the_code_names_no_issue_numbers():
    """Code, comments, ``--help`` and tests say what the code does, not which issue made it."""
    code = [ROOT / "torchagent", ROOT / "controllers", ROOT / "tools", *sorted((ROOT / "tests").glob("*.py"))]
    found = [f for f in issue_numbers(code) if "__pycache__" not in f and ".so:" not in f]
    assert not found, "issue numbers (history belongs in CHANGELOG.md):\n" + "\n".join(found)


def test_the_readmes_python_example_runs(tmp_path):
    """From an empty folder, as a notebook would: shipped names only, no path into the clone."""
    code = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(code) == 1
    done = subprocess.run([sys.executable, "-c", code[0]], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert lines[0].startswith("(3, 8, 2)") and lines[1] == "torch.Size([1000, 61, 3])"
    assert abs(float(lines[2].strip("[]").split()[1]) - 0.03) < 0.003  # the sensed side current, m/s


def _code_lines(path) -> set[str]:
    """The lines of a source file, stripped, a C macro's line continuations taken off."""
    return {line.strip().rstrip("\\").strip() for line in path.read_text().splitlines()}


def test_extendings_worked_example_matches_the_source():
    """docs/extending.md names functions and macros as ``path:NAME`` and shows its edits as diffs:
    every name is defined in that file, and every line a diff keeps or removes is a line of the
    file it edits, so the example cannot drift from the code it tells a reader to change."""
    text = (ROOT / "docs" / "extending.md").read_text()
    named = re.findall(r"`((?:torchagent|controllers)/[\w/]+\.(?:py|c)):(\w+)`", text)
    assert len(named) >= 5
    for rel, name in named:
        source = (ROOT / rel).read_text()
        defined = (rf"^(#define {name}\b|[^;/*]*\b{name}\([^;]*$)" if rel.endswith(".c")  # a macro, a function's head
                   else rf"^\s*(def |class ){name}\b|^{name}\s*[:=]")
        assert re.search(defined, source, re.M), f"{rel} defines no {name} (docs/extending.md)"
    blocks = list(re.finditer(r"```diff\n(.*?)```", text, re.S))
    assert len(blocks) >= 2
    for block in blocks:
        before = re.findall(r"`((?:torchagent|controllers)/[\w/]+\.(?:py|c))(?::\w+)?`", text[:block.start()])
        lines = _code_lines(ROOT / before[-1])
        for line in block.group(1).splitlines():
            kept = line[1:].strip()
            if line[:1] in (" ", "-") and kept and kept != "...":
                assert kept in lines, f"{before[-1]} has no line {kept!r} (docs/extending.md's diff)"
