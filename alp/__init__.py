"""alp: Action-Aware Embodied Learning for Perception."""
import os as _os

__version__ = "0.1.0"

# OpenMP threads that wait by sleeping, not spinning (read once, when torch loads, so it is set
# here before any alp module imports torch). With 2 torch threads on a 2-core machine shared
# with other jobs, spinning threads burn the time slices their partner needs: measured under
# load ~13, one rnd_alp cpu-scale PPO update took 61 s with the default policy and 6.5 s with
# PASSIVE (5.4 s on 1 thread); see docs/benchmarks.md. Set OMP_WAIT_POLICY yourself to override;
# OMP_WAIT_POLICY=default leaves OpenMP's own default (what alp did before), for benchmarks.
if _os.environ.get("OMP_WAIT_POLICY", "").lower() == "default":
    del _os.environ["OMP_WAIT_POLICY"]
else:
    _os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from alp.allocator import configure as _configure_allocator  # noqa: E402  (before any large tensor)

_configure_allocator()
