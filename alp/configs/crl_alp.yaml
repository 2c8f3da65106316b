# CRL-ALP (ours): as RND-ALP with the CRL reward (1 - similarity of two augmented views). The
# contrastive loss trains the shared backbone too (reward.encoder=shared): with PPO and IDM,
# every objective optimises the same M_repr (paper section 1). Its reward optimiser (lr 1e-4)
# steps the backbone besides PPO's. The reward is centred (issue 11, see crl.yaml).
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
idm: {enabled: true, encoder: policy}
reward: {type: crl, encoder: shared}
ppo: {normalize_rewards: centered}
