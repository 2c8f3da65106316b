# CRL-ALP with SimCLR (paper appendix C): M_repr is trained by PPO, a single-step IDM
# (a_t from o_t, o_{t+1}) and SimCLR's InfoNCE on two augmented views (projection 256 -> 128,
# temperature 0.07); the CRL reward 1 - sim(view 1, view 2) reads a momentum copy of M_repr.
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
idm: {enabled: true, encoder: policy, k: 1}
reward: {type: crl, encoder: momentum, momentum: 0.95, crl_hidden: 256, crl_out: 128}
