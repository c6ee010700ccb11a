"""The scenarios and fleet files shipped with the package, addressable by name.

Why: a user who installs the wheel has no checkout, so ``config/`` must travel inside the
package (``companion/bundled`` is that folder, as package data) and be reachable as
``fleet-sim offline paper_keeping`` (and a file in a bundled subfolder as
``fleet-sim run airspace/north``). A path that exists always wins over a bundled name, so a
user's own ``paper_keeping.toml`` in the working directory is never shadowed.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Literal

__all__ = ["Kind", "bundled_names", "not_found", "resolve"]

#: Bundled file kinds: ``scenarios`` (config/scenarios) and ``fleet`` (config/fleet).
Kind = Literal["scenarios", "fleet"]


def _folder(kind: Kind) -> Path:
    return Path(str(resources.files("companion.bundled") / kind))


def bundled_names(kind: Kind) -> list[str]:
    """The names of the bundled files of ``kind``, sorted (``airspace/north``, ``crossing``,
    ...): the path below the kind's folder, without ``.toml``."""
    folder = _folder(kind)
    return sorted(p.relative_to(folder).with_suffix("").as_posix()
                  for p in folder.rglob("*.toml")) if folder.is_dir() else []


def resolve(name_or_path: str | Path, kind: Kind) -> Path:
    """``name_or_path`` as a file: an existing path as it is, else the bundled file of that name.

    A name that is neither comes back unchanged, so the loader's "no such file" error names
    what the user typed (and the caller can list :func:`bundled_names`).
    """
    path = Path(name_or_path)
    if path.exists() or path.is_absolute() or ".." in path.parts:
        return path
    bundled = _folder(kind) / (path if path.suffix == ".toml" else path.with_name(f"{path.name}.toml"))
    return bundled if bundled.is_file() else path


def not_found(name_or_path: str | Path, kind: Kind) -> str:
    """What to say when ``name_or_path`` is no file: for a bare name, the bundled choices too."""
    path = Path(name_or_path)
    what = "scenario file" if kind == "scenarios" else "config file"
    if path.is_absolute() or ".." in path.parts:
        return f"{path}: no such {what}"
    return (f"{path}: no such {what}, and no bundled one of that name "
            f"(bundled: {', '.join(bundled_names(kind))})")
