"""The repository documents itself: no file cites design notes kept outside it, and every ``docs/`` link resolves.

Users get the repository only, so a pointer to the developers' own folder beside it (or to the note files kept
there) is a dead end; the project's documentation is ``docs/`` (``docs/README.md``). The names searched for
are built by concatenation, so that this file does not match itself.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

#: names of the developers' notes outside the repository, and the folder that holds them
FORBIDDEN = ("DESIGN" + ".md", "PLATFORMS" + ".md", "CPU-SCALE" + ".md", ".." + "/shared")
#: the developers' own papers (their brief, their numbered work items) are not the users' to read either
FORBIDDEN_WORDS = re.compile(r"\bthe (?:project )?" + "brief" + r"\b|\(" + "brief" + r"[,:)]|\b" + "issue" + r" \d+\b",
                             re.IGNORECASE)
#: ``docs/<page>.md`` or ``docs/<page>.md#anchor`` as code, comments and pages mention them
DOCS_MENTION = re.compile(r"(?<![\w./-])docs/([A-Za-z0-9_][\w./-]*?\.md)(?:#([\w-]+))?")
#: relative Markdown links inside the pages: ``[text](page.md#anchor)``
MD_LINK = re.compile(r"\]\(([^)\s]+?)\)")


def tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout (git ls-files failed): nothing to list")
    return [ROOT / p for p in out.decode("utf-8").split("\0") if p and (ROOT / p).is_file()]


def text_of(path: Path) -> str | None:
    data = path.read_bytes()
    if b"\0" in data:
        return None  # binary
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    out, seen = set(), {}
    in_code = False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            in_code = not in_code
            continue
        m = None if in_code else re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            base = slug(m.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")
    return out


def test_no_file_cites_notes_outside_the_repository():
    hits = []
    for path in tracked_files():
        text = text_of(path)
        if text is None:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            for name in FORBIDDEN:
                if name in line:
                    hits.append(f"{path.relative_to(ROOT)}:{i}: {name} ({line.strip()[:100]})")
            m = FORBIDDEN_WORDS.search(line)
            if m and not str(path.relative_to(ROOT)).startswith(("benchmarks/results/", "tests/golden/")):
                hits.append(f"{path.relative_to(ROOT)}:{i}: {m.group(0)} ({line.strip()[:100]})")
    assert not hits, ("cite the project's docs/ instead (docs/README.md lists the pages):\n" + "\n".join(hits))


def _check(target: Path, anchor: str | None, where: str, problems: list[str]) -> None:
    if not target.is_file():
        problems.append(f"{where}: {target.relative_to(ROOT) if target.is_relative_to(ROOT) else target} "
                        "does not exist")
    elif anchor and anchor not in anchors(target):
        problems.append(f"{where}: {target.relative_to(ROOT)} has no heading with anchor #{anchor}")


def test_every_docs_link_resolves():
    problems, checked = [], 0
    for path in tracked_files():
        text = text_of(path)
        if text is None:
            continue
        rel = path.relative_to(ROOT)
        for i, line in enumerate(text.splitlines(), 1):
            for m in DOCS_MENTION.finditer(line):
                checked += 1
                _check(ROOT / "docs" / m.group(1), m.group(2), f"{rel}:{i}", problems)
            if path.suffix == ".md" and (path.parent == DOCS or path == ROOT / "README.md"):
                for m in MD_LINK.finditer(line):
                    target = m.group(1)
                    if re.match(r"[a-z][a-z0-9+.-]*:", target):
                        continue  # a URL
                    file, _, anchor = target.partition("#")
                    if file and not file.endswith(".md"):
                        continue  # a link to a source file or folder is not a page
                    checked += 1
                    _check((path.parent / file).resolve() if file else path, anchor or None, f"{rel}:{i}",
                           problems)
    assert checked > 0, "found no docs/ links at all: is the pattern broken?"
    assert not problems, "broken documentation links:\n" + "\n".join(problems)


def test_the_docs_index_lists_every_page():
    index = (DOCS / "README.md").read_text(encoding="utf-8")
    pages = sorted(p.name for p in DOCS.glob("*.md") if p.name != "README.md")
    assert pages, "docs/ has no pages"
    missing = [p for p in pages if f"]({p})" not in index]
    assert not missing, f"docs/README.md does not link to {missing}"


@pytest.mark.parametrize("heading, anchor", [
    ("Where the AlexNet trunk comes from", "where-the-alexnet-trunk-comes-from"),
    ("consistency (Tables 2 and 5)", "consistency-tables-2-and-5"),
    ("The run directory and results.json", "the-run-directory-and-resultsjson"),
    ("Reference rows: oracle and copy-last", "reference-rows-oracle-and-copy-last"),
])
def test_anchor_slugs_follow_github(heading, anchor):
    assert slug(heading) == anchor
