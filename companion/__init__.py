"""Per-airframe flight companion: velocity-obstacle avoidance for PX4 formations (Wang & Hu)."""

import os

# The core's matrix products are small (inner dimension 5): BLAS threads only contend with the
# other companions and simulators on the same cores (measured: 4x slower on 2 loaded cores).
# Set before numpy loads; a caller's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
