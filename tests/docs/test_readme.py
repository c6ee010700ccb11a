"""The README is a front page whose Layout block matches the tree.

The block names every module and folder of ``companion/``, ``sim/`` and ``tests/`` and every
top-level entry of the repository that is not build output; every path it names exists. Its
links resolve: files to files, ``page.md#anchor`` to a heading of that page.
"""

from __future__ import annotations

import re
from pathlib import Path

from markdown.extensions.toc import slugify

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
#: The front page stays a front page; the rest belongs in docs/.
MAX_LINES = 250
#: Build output, caches and per-machine state: never in the layout.
NOT_SOURCE = {"out", "site", "build", "__pycache__", ".venv"}


def layout() -> list[str]:
    """Every path the Layout block names (``companion/avoidance/``, ``sim/cli.py``, ...)."""
    text = README.read_text()
    block = re.search(r"^## Layout\n+```\n(.*?)^```", text, re.S | re.M)
    assert block, "README.md has no '## Layout' section with a code block"
    paths: list[str] = []
    parent = ""
    for line in block.group(1).splitlines():
        m = re.match(r"^( *)(\S+)", line)
        if not m or len(m.group(1)) > 2:
            continue  # a continuation of a description
        name = m.group(2)
        if not m.group(1):
            parent = name if name.endswith("/") else ""
            paths.append(name)
        else:
            assert parent, f"README layout: {name!r} is indented under no folder"
            paths.append(parent + name)
    return paths


def test_readme_is_a_front_page() -> None:
    lines = len(README.read_text().splitlines())
    assert lines <= MAX_LINES, (f"README.md has {lines} lines (at most {MAX_LINES}): move the "
                                f"detail into a page under docs/ and link it")


def test_every_path_the_layout_names_exists() -> None:
    missing = [p for p in layout() if not (ROOT / p.rstrip("/")).exists()
               and not (ROOT / p.rstrip("/")).is_symlink()]
    assert not missing, f"README layout names paths that do not exist: {missing}"


def _entries(folder: str) -> set[str]:
    found = set()
    for child in (ROOT / folder).iterdir():
        if child.name in NOT_SOURCE or child.name.startswith(".") or child.name == "__init__.py":
            continue
        if child.is_dir() and not child.is_symlink():
            found.add(f"{folder}/{child.name}/")
        elif child.suffix == ".py" or child.is_symlink():
            found.add(f"{folder}/{child.name}")
    return found


def test_the_layout_names_every_module_and_folder() -> None:
    named = set(layout())
    wanted = _entries("companion") | _entries("sim")
    wanted |= {f"tests/{d.name}/" for d in (ROOT / "tests").iterdir()
               if d.is_dir() and d.name not in NOT_SOURCE and not d.name.startswith(".")}
    wanted |= {c.name + ("/" if c.is_dir() else "") for c in ROOT.iterdir()
               if not c.name.startswith(".") and c.name not in NOT_SOURCE
               and not c.name.endswith(".egg-info") and (c.is_dir() or c.suffix in {".md", ".toml", ".yml"}
                                                         or c.name == "Makefile")
               and c.name != "README.md"}
    left_out = sorted(wanted - named)
    assert not left_out, f"README layout leaves out: {left_out} (add a line for each)"


def _anchors(page: Path) -> set[str]:
    return {slugify(re.sub(r"[`*]", "", h), "-")
            for h in re.findall(r"^#+ (.+)$", page.read_text(), re.M)}


def test_readme_links_resolve() -> None:
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", README.read_text()):
        if re.match(r"[a-z]+://", target):
            continue
        path, _, anchor = target.partition("#")
        file = ROOT / path
        if not file.exists():
            broken.append(target)
        elif anchor and anchor not in _anchors(file):
            broken.append(target)
    assert not broken, f"README links that lead nowhere: {broken}"
