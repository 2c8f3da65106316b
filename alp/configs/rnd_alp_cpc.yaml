# RND-ALP with CPC (paper appendix C): M_repr is trained by PPO, a single-step IDM
# (a_t from o_t, o_{t+1}) and CPC (positives within 4 steps of the same episode, negatives
# from the other envs of the minibatch); the RND reward reads a momentum copy of M_repr.
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
idm: {enabled: true, encoder: policy, k: 1}
reward: {type: rnd, encoder: momentum, momentum: 0.95}  # our choice: the paper gives no value (per update)
contrastive: {type: cpc, coef: 1.0, proj_hidden: 256, proj_dim: 128, pred_hidden: 256, max_offset: 4,
              max_anchors: 256}
scales:
  smoke:
    ppo: {num_minibatches: 1}  # both smoke envs in one minibatch: CPC's negatives come from the other env
    contrastive: {proj_hidden: 64, proj_dim: 64, pred_hidden: 64, max_anchors: 64}
