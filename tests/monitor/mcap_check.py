"""A recording checked by readers that are not the writer's library: pymcap-cli (``doctor``,
``info-json``; PyPI, in the ``test`` extra) and the TypeScript ``@mcap/core`` that Foxglove
uses (npm, installed by the first test that needs it into a per-user cache), plus Foxglove's
JSON-schema rules and ``jsonschema`` validation of every message against its channel's schema.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from .foxglove_rules import foxglove_problems

__all__ = ["check_recording"]

HERE = Path(__file__).resolve().parent
NPM_PACKAGES = ["@mcap/core@2", "@mcap/support@1"]
CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "formation-companion" / "mcap-npm"


def _pymcap(*args: str) -> str:
    exe = Path(sys.executable).with_name("pymcap-cli")
    proc = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=120)
    return proc.stdout


def _node_reader() -> Path:
    """The cache dir holding @mcap/core and @mcap/support (npm install on first use)."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.fail("node and npm are needed to read recordings as Foxglove does "
                    "(apt-get install nodejs npm)")
    if not (CACHE / "node_modules" / "@mcap" / "support").is_dir():
        CACHE.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--silent",
                               "--prefix", str(CACHE), *NPM_PACKAGES],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"npm install {NPM_PACKAGES} failed: {proc.stderr[-2000:]}"
    return CACHE


def check_recording(path: Path) -> dict[str, Any]:
    """Assert that independent readers find a sound, Foxglove-readable recording; returns
    ``{"messages": n, "topics": {topic: count}}`` as they read it."""
    findings = [json.loads(line) for line in _pymcap("doctor", "--format", "jsonl", str(path))
                .splitlines() if line.startswith("{")]
    summary = [f for f in findings if f["type"] == "summary"]
    assert len(summary) == 1 and summary[0]["complete"], findings
    bad = [f for f in findings if f.get("severity") in ("error", "warning")]
    assert bad == [], bad
    info = json.loads(_pymcap("info-json", str(path)))
    topics = {c["topic"]: c["message_count"] for c in info["channels"]}
    assert sum(topics.values()) == info["statistics"]["message_count"] == summary[0]["messages"]

    cache = _node_reader()
    proc = subprocess.run(["node", str(HERE / "mcap_read.js"), str(path)], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "NODE_PATH": str(cache / "node_modules")})
    assert proc.returncode == 0, proc.stderr
    ts = json.loads(proc.stdout)
    assert ts["footer"] and ts["messages"] == summary[0]["messages"]
    assert {c["topic"] for c in ts["channels"].values()} == set(topics)
    for channel, sequences in ts["sequences"].items():  # 1, 2, 3, ... on each channel
        assert sequences == list(range(1, len(sequences) + 1)), channel
    for schema in ts["schemas"].values():
        assert schema["encoding"] == "jsonschema" and foxglove_problems(schema["data"]) == []

    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f)
        validators: dict[int, jsonschema.Draft202012Validator] = {}
        for schema, _, message in reader.iter_messages():
            if schema.id not in validators:
                validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            validators[schema.id].validate(json.loads(message.data))
    return {"messages": summary[0]["messages"], "topics": topics}
