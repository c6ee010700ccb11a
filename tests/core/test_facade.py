"""The core's public face stays small: the facade's names, and no caller past it.

The pipeline's stages live in the private modules of :mod:`companion.avoidance`; the flight
side and the simulators use only the facade, so that the stages can change without them.
"""

import ast
from pathlib import Path

import companion.avoidance as avoidance

ROOT = Path(__file__).resolve().parents[2]
PUBLIC = {"AvoidanceParams", "Circle", "Decision", "Fence", "FormationState", "MemberRow", "Part", "Planner",
          "Spheres", "Strategy", "confirm", "fleet_step", "member_rows", "plan_formation"}


def test_the_facade_exports_only_the_public_names() -> None:
    assert set(avoidance.__all__) == PUBLIC
    assert all(getattr(avoidance, name, None) is not None for name in PUBLIC)


def test_callers_outside_the_core_import_only_the_facade() -> None:
    past: list[str] = []
    files = [p for d in ("companion", "sim") for p in (ROOT / d).rglob("*.py")
             if "avoidance" not in p.relative_to(ROOT).parts]
    assert len(files) > 20  # the walk found the sources
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module:
                module = "." * node.level + node.module
                names = {a.name for a in node.names}
                if module.split(".")[-1] == "avoidance" and not names <= PUBLIC:
                    past.append(f"{path.relative_to(ROOT)}: {sorted(names - PUBLIC)}")
                if "avoidance._" in module:
                    past.append(f"{path.relative_to(ROOT)}: {module}")
            if isinstance(node, ast.Import):
                past.extend(f"{path.relative_to(ROOT)}: {a.name}" for a in node.names
                            if "avoidance._" in a.name)
    assert not past, f"imports past the facade of companion.avoidance: {past}"
