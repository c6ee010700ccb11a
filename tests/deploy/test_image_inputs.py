"""docker/inputs.sh, the hash docker/build.sh labels the image with: it covers what the
Dockerfile copies (a changed, added or removed file changes it) and nothing it leaves out."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
INPUTS = ROOT / "docker" / "inputs.sh"
COPIED = ["pyproject.toml", "README.md", "companion", "sim", "config", "docker/Dockerfile",
          ".dockerignore"]


def _hash(root: Path) -> str:
    return subprocess.run([str(INPUTS), str(root)], capture_output=True, text=True, check=True,
                          timeout=60).stdout.strip()


def test_the_hash_follows_the_copied_files_only(tmp_path: Path) -> None:
    tree = tmp_path / "tree"
    for name in COPIED:
        src, dst = ROOT / name, tree / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, symlinks=True,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, dst)
    base = _hash(tree)
    assert len(base) == 64 and base == _hash(tree)
    # What .dockerignore leaves out, and what the Dockerfile does not copy, do not count.
    (tree / "companion" / "__pycache__").mkdir(exist_ok=True)
    (tree / "companion" / "__pycache__" / "kernels.nbi").write_bytes(b"numba index")
    (tree / "tests").mkdir()
    (tree / "tests" / "test_x.py").write_text("x = 1\n")
    assert _hash(tree) == base
    kernels = tree / "companion" / "kernels.py"
    kernels.write_text(kernels.read_text() + "\n")
    changed = _hash(tree)
    assert changed != base
    (tree / "sim" / "new.py").write_text("")
    assert _hash(tree) not in (base, changed)
    (tree / "sim" / "new.py").unlink()
    assert _hash(tree) == changed
    (tree / "docker" / "Dockerfile").write_text("FROM scratch\n")
    assert _hash(tree) != changed


def test_a_tree_without_the_inputs_is_refused(tmp_path: Path) -> None:
    result = subprocess.run([str(INPUTS), str(tmp_path)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode != 0 and "missing" in result.stderr
