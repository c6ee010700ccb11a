"""Per-airframe flight companion: velocity-obstacle avoidance for PX4 formations (Wang & Hu)."""

import os
from importlib import metadata

# The core's matrix products are small (inner dimension 5): BLAS threads only contend with the
# other companions and simulators on the same cores (measured: 4x slower on 2 loaded cores).
# Set before numpy loads; a caller's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["DISTRIBUTION", "package_version"]

#: The distribution that installs the top-level packages ``companion`` and ``sim``.
DISTRIBUTION = "formation-companion"


def package_version() -> str:
    """The installed version (``--version`` of both commands)."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"
