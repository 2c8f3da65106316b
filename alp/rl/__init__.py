"""Stage 1: exploration with PPO and intrinsic rewards (this package's modules import torch;
this file does not, so that ``alp --help`` builds its parser without it)."""

# The networks of a run that `alp eval-policy` can replay: the trained policy, or the same
# network as initialised.
CHECKPOINTS = ("final", "start")
