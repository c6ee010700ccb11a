"""docs/results.md is generated from every kept benchmark output, and an output the hook
cannot read fails it (``docs/hooks/results.py``). Pure file reading: well under a second."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
import time
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _hook() -> ModuleType:
    spec = importlib.util.spec_from_file_location("results_hook", ROOT / "docs/hooks/results.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while being built
    spec.loader.exec_module(module)
    return module


results = _hook()


def test_the_page_lists_every_kept_output_with_what_it_records() -> None:
    page = results.render(ROOT)
    kept = results.kept_outputs(ROOT)
    assert len(kept) >= 20, f"only {len(kept)} kept outputs found under benchmarks/"
    for file in kept:
        path = file.relative_to(ROOT).as_posix()
        assert f"## `{path}`" in page, f"docs/results.md lacks {path}"
    heads = page.count("| recorded | |")
    assert heads >= len(kept), "an output without its table of what the run recorded"
    for fact in ("command", "commit", "machine", "CPU stolen"):
        assert page.count(f"| {fact} | ") == heads, f"a run without its '{fact}' row"


def test_the_page_is_in_the_site_and_generated_there() -> None:
    assert results.MARKER in (ROOT / "docs/results.md").read_text()
    settings = (ROOT / "mkdocs.yml").read_text()
    assert "docs/hooks/results.py" in settings and "results.md" in settings.split("\nnav:")[1]


def test_every_old_output_named_in_legacy_exists() -> None:
    """An entry for an output that is gone would hide a rename of the output."""
    names = {f.name for f in results.kept_outputs(ROOT)}
    assert not set(results.LEGACY) - names, f"LEGACY names outputs that are gone: " \
        f"{sorted(set(results.LEGACY) - names)}"


def _tree(tmp_path: Path, name: str, text: str) -> Path:
    (tmp_path / "benchmarks").mkdir(parents=True)
    (tmp_path / "benchmarks" / name).write_text(text)
    return tmp_path


HEADER = {"command": "python benchmarks/bench_x.py 8", "commit": "abc1234", "dirty": False,
          "utc": "2026-12-18T18:00:00Z", "cores": 2, "cpu": "Some CPU", "load": [1.0, 2.0, 3.0]}


def test_a_run_header_and_footer_become_the_runs_facts(tmp_path: Path) -> None:
    old = {**HEADER, "utc": "2026-12-18T17:00:00Z", "commit": "0dd0001"}
    text = "\n".join([
        "results from before the headers", "",
        "# run: " + json.dumps(old), "N  ms", "8  1.5",
        "# run: " + json.dumps(HEADER), "N  ms", "8  1.2",
        '# run end: {"wall_s": 3.0, "steal_pct": 4.5, "load": [1, 1, 1]}'])
    page = results.render(_tree(tmp_path, "bench_x.out.txt", text))
    assert "| commit | `abc1234` |" in page and "| machine | 2 cores, Some CPU |" in page
    assert "| CPU stolen | 4.5 % over the run (3.0 s) |" in page
    assert "8  1.2" in page and "8  1.5" not in page, "the newest run is the current one"
    assert "not shown: 2" in page and "`0dd0001`" in page, "the older runs are counted"


def test_an_output_without_a_header_says_not_recorded(tmp_path: Path) -> None:
    page = results.render(_tree(tmp_path, "bench_y.out.txt", "N  ms\n8  1.2\n"))
    for fact in ("command", "commit", "machine", "CPU stolen"):
        assert f"| {fact} | not recorded |" in page


@pytest.mark.parametrize(("name", "text", "said"), [
    ("bench_x.out.txt", "# run: {not json\n8 1.2\n", "not JSON"),
    ("bench_x.out.txt", '# run: {"commit": "abc1234"}\n8 1.2\n', "without a command"),
    ("bench_x.out.txt", "# only comments\n", "no result lines"),
    ("bench_x.out.txt", 'N ms\n{"case": "a", "ms": 1.2\n', ""),
    ("bench_x.out.txt", 'N ms\n{"case": "a", ms: 1.2}\n', "does not decode"),
    ("bench_fleet.out.txt", "no line of this file starts a run\n1 2 3\n", "no line starts a run"),
    ("encounters.json", '{"model": {"name": "m"}}', "not the JSON of fleet-sim encounters"),
    ("other.json", "[1, 2]", "unknown form"),
])
def test_an_output_it_cannot_read_fails_naming_the_file(tmp_path: Path, name: str, text: str,
                                                        said: str) -> None:
    root = _tree(tmp_path, name, text)
    if not said:  # a JSON line cut short is no JSON line: shown as text, and nothing fails
        assert '{"case": "a", "ms": 1.2' in results.render(root)
        return
    with pytest.raises(results.ResultsError) as raised:
        results.render(root)
    assert f"benchmarks/{name}" in str(raised.value) and said in str(raised.value)


def test_the_header_helper_writes_what_the_hook_reads(tmp_path: Path) -> None:
    """benchmarks/_header.py's lines, round trip through the hook."""
    spec = importlib.util.spec_from_file_location("_header", ROOT / "benchmarks/_header.py")
    assert spec is not None and spec.loader is not None
    header = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = header
    spec.loader.exec_module(header)
    out = tmp_path / "lines.txt"
    with out.open("w") as stream:
        run = header.start(stream)
        print("N  ms\n8  1.2", file=stream)
        time.sleep(0.1)  # /proc/stat counts in 10 ms ticks: a run of none has no share stolen
        run.finish()
    root = _tree(tmp_path / "tree", "bench_z.out.txt", out.read_text())
    page = results.render(root)
    assert "| commit | not recorded |" not in page or shutil.which("git") is None
    assert "| machine | not recorded |" not in page
    assert "CPU stolen | not recorded" not in page or not Path("/proc/stat").exists()
    assert "8  1.2" in page
