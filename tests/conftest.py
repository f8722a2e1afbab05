"""Before any test module imports numpy or torch: `rlks_ros` sets the portable kernel choice
(`rlks_ros/numerics.py`), so every test computes with the kernels the committed records were made
with, on any x86-64 CPU with AVX2."""

import rlks_ros  # noqa: F401
