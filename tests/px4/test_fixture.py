"""The px4_sitl_dir fixture (tests/conftest.py): absent PX4 SITL skips with the reason and the
build; $PX4_SITL_DIR set to something that is not PX4 SITL fails (CI asked for PX4)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from sim.px4sitl import PX4_SITL_ENV

CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"


def _conftest():  # type: ignore[no-untyped-def]
    return next(m for m in list(sys.modules.values())
                if getattr(m, "__file__", None) and Path(m.__file__).resolve() == CONFTEST)


def _fixture_body():  # type: ignore[no-untyped-def]
    fixture = _conftest().px4_sitl_dir
    return getattr(fixture, "__wrapped__", None) or fixture._get_wrapped_function()


def test_absent_px4_skips_naming_the_variable_and_the_build(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PX4_SITL_ENV, raising=False)
    monkeypatch.setattr(_conftest(), "DEFAULT_PX4_SITL_DIR", tmp_path / "no-px4")
    with pytest.raises(pytest.skip.Exception, match=rf"real PX4 SITL absent: \${PX4_SITL_ENV} "
                                                    r"is not set.*make px4_sitl_default"):
        _fixture_body()()


def test_a_wrong_env_var_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(PX4_SITL_ENV, str(tmp_path))
    with pytest.raises(pytest.fail.Exception, match=rf"\${PX4_SITL_ENV}={tmp_path}: .*no run-sih.sh"):
        _fixture_body()()
