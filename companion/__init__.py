"""Per-airframe flight companion: velocity-obstacle avoidance for PX4 formations (Wang & Hu)."""

from importlib import metadata

__all__ = ["DISTRIBUTION", "package_version"]

#: The distribution that installs the top-level packages ``companion`` and ``sim``.
DISTRIBUTION = "formation-companion"


def package_version() -> str:
    """The installed version (``--version`` of both commands)."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"
