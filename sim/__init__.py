"""Simulation side: PX4-SITL-style MAVLink emulator, offline numerical simulator, scenario runner."""

import os

# As in companion/__init__.py: the core's small matrix products run single-threaded.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
