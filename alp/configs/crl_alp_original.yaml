# CRL-ALP as alp shipped it before session 9: the InfoNCE trains the shared backbone too
# (reward.encoder=shared, its reward optimiser steps M_repr besides PPO's), with the original CRL
# code's views. At cpu scale its policy drifted to "forward" on most runs and covered less than
# random (docs/baselines.md, "CRL's views" and "Why crl_alp drifts to forward"). Kept to rerun
# those measurements; `crl_alp` reads its reward from CRL's own encoder.
base: crl_alp
reward: {encoder: shared}
