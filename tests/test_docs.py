"""The docs' Python code blocks run, and their relative links and images exist.

Every ```` ```python ```` block of ``README.md`` and ``docs/**/*.md`` runs here: one test per
page, its blocks in order in one namespace, as a reader pasting them one after another would.
Shell blocks (``bash``, ``text``) are not run. A page runs in a scratch copy of the repository's
place beside ``../shared`` (the folder ``shared`` next to the checkout, linked in when present),
so a block reads ``../shared/...`` as it would from the repository root and writes nothing into
the checkout.

A block that needs data outside the project says so in its first line, naming the path from the
repository root::

    # Needs ../shared/data/gelsight_mini/press_and_slide.avi

Where that path does not exist the page's test stops there and is skipped (the blocks after it
may use what it defined); the blocks before it have run.

The links: every relative ``[text](target)`` and ``![alt](image)`` of these pages must name an
existing file or folder (Sphinx, ``make docs``, checks the site's cross-references as well).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = sorted([ROOT / "README.md", *(ROOT / "docs").rglob("*.md")])
FENCE = re.compile(r"^(?P<indent>[ ]*)(?P<fence>`{3,}|~{3,})(?P<info>[^\n`]*)$")
NEEDS = re.compile(r"^#\s*Needs\s+(?P<path>\S+)")
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\((?P<target><[^>]+>|[^)\s]+)(?:\s+\"[^\"]*\")?\)")


def page_id(page: Path) -> str:
    return str(page.relative_to(ROOT))


def code_blocks(text: str) -> list[tuple[int, str, str]]:
    """``(line, language, code)`` of each fenced block of a Markdown page, in order."""
    blocks = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        opened = FENCE.match(lines[i])
        if not opened:
            i += 1
            continue
        fence, indent = opened["fence"], len(opened["indent"])
        language = opened["info"].strip().split(" ")[0].strip("{}")
        body = []
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            body.append(lines[j][indent:] if lines[j][:indent].strip() == "" else lines[j])
            j += 1
        blocks.append((i + 1, language, "\n".join(body) + "\n"))
        i = j + 1
    return blocks


def python_blocks(page: Path) -> list[tuple[int, str]]:
    return [(line, code) for line, lang, code in code_blocks(page.read_text()) if lang == "python"]


def outside_code(text: str) -> str:
    """The page without its fenced blocks and inline code, where links are not links."""
    kept, inside = [], None
    for line in text.splitlines():
        opened = FENCE.match(line)
        if inside is None and opened:
            inside = opened["fence"]
        elif inside is not None and line.strip().startswith(inside):
            inside = None
        elif inside is None:
            kept.append(re.sub(r"`[^`]*`", "", line))
    return "\n".join(kept)


def test_code_blocks_are_found():
    text = (
        "intro\n\n```python\nx = 1\n```\n\n```bash\nmake demo\n```\n\n  ```python\n  y = x\n  ```\n"
    )
    assert code_blocks(text) == [
        (3, "python", "x = 1\n"),
        (7, "bash", "make demo\n"),
        (11, "python", "y = x\n"),
    ]


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks(p)], ids=page_id)
def test_python_blocks_run(page, tmp_path, monkeypatch):
    shared = ROOT.parent / "shared"
    if shared.is_dir():
        (tmp_path / "shared").symlink_to(shared)
    cwd = tmp_path / ROOT.name
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    for line, code in python_blocks(page):
        needs = NEEDS.match(code)
        if needs and not (cwd / needs["path"]).exists():
            pytest.skip(f"{page_id(page)}:{line} needs {needs['path']}, which is not here")
        try:
            exec(compile(code, f"{page_id(page)}:{line}", "exec"), namespace)
        except Exception as error:
            raise AssertionError(
                f"the block at {page_id(page)}:{line} failed: {error!r}"
            ) from error


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_relative_links_exist(page):
    missing = []
    for match in LINK.finditer(outside_code(page.read_text())):
        target = match["target"].strip("<>")
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL, or an anchor of the same page
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            missing.append(target)
    assert not missing, f"{page_id(page)} links to files that do not exist: {missing}"


def test_the_readme_stays_short():
    # The quick start, what the project is, one figure, the headline table and links.
    assert len((ROOT / "README.md").read_text().splitlines()) < 150
