"""Shared test set-up."""

# Hypothesis's pytest plugin imports this lazily while printing the summary, after the tests'
# MAVSDK and Zenoh threads have run; pytest then rewrites it with ast.parse, which on CPython
# 3.11.7 can fail with "SystemError: AST constructor recursion depth mismatch" and turn a green
# run red. Importing it at collection time, before any thread exists, avoids that late parse.
import hypothesis.internal.observability  # noqa: F401


def pytest_sessionstart(session: object) -> None:
    """The avoidance kernels compiled (or loaded from numba's cache) once, before any test: on
    a fresh clone the emulated fleets' companions would otherwise all compile at once."""
    from companion import kernels

    kernels.warm_up()
