"""Shared test set-up."""

# Hypothesis's pytest plugin imports this lazily while printing the summary, after the tests'
# MAVSDK and Zenoh threads have run; pytest then rewrites it with ast.parse, which on CPython
# 3.11.7 can fail with "SystemError: AST constructor recursion depth mismatch" and turn a green
# run red. Importing it at collection time, before any thread exists, avoids that late parse.
import hypothesis.internal.observability  # noqa: F401
