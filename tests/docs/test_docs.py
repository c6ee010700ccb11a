"""The documentation site builds strictly: every MkDocs warning fails, a link to a page or an
anchor that does not exist among them (``validation`` in ``mkdocs.yml``).

The build also runs the hook that generates the configuration reference from the schemas
(``docs/hooks/config_reference.py``), which fails on a schema field without a meaning.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import msgspec.inspect as mi

from companion import config, scenario

ROOT = Path(__file__).resolve().parents[2]
#: The build takes a few seconds (3-6 s measured here); a minute means something is wrong.
BUILD_TIMEOUT_S = 60


def build(config_file: Path, site: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config_file),
         "--site-dir", str(site)],
        cwd=ROOT, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})


def test_the_site_builds_strictly(tmp_path: Path) -> None:
    start = time.monotonic()
    done = build(ROOT / "mkdocs.yml", tmp_path / "site")
    print(f"mkdocs build --strict: {time.monotonic() - start:.1f} s")
    assert done.returncode == 0, f"make docs fails:\n{done.stdout}\n{done.stderr}"
    page = (tmp_path / "site" / "configuration" / "index.html").read_text()
    for cls in (scenario.Limits, config.Control, config.Overrides):
        for field in mi.type_info(cls).fields:
            assert f"<code>{field.name}</code>" in page, (
                f"the configuration reference lacks {cls.__name__}.{field.name}")
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    assert api.count("doc-heading") > 10, "the API reference rendered no objects"
    assert ":class:" not in api, "a Sphinx role reached the API reference as text"


def test_a_broken_internal_link_fails_the_build(tmp_path: Path) -> None:
    """The strictness the site relies on: the same settings, one page with a dead link."""
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# Home\n\n[the bus](bus.md#no-such-section)\n")
    (docs / "bus.md").write_text("# Bus\n\n## Keys\n")
    settings = (ROOT / "mkdocs.yml").read_text()
    settings = settings.split("\nnav:")[0].replace("docs_dir: docs", f"docs_dir: {docs}")
    settings = settings.replace("  - docs/hooks/", f"  - {ROOT / 'docs/hooks'}/")
    (tmp_path / "mkdocs.yml").write_text(settings)
    done = build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert done.returncode != 0, "a link to a missing anchor passed the strict build"
    assert "no-such-section" in done.stdout + done.stderr
