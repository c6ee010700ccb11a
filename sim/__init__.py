"""Simulation side: offline simulator, PX4-SITL-style emulator, live runner, metrics."""

import os

# As in companion/__init__.py: the core's small matrix products run single-threaded.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
