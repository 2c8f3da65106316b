# CRL-ALP (ours): as RND-ALP with the CRL reward (1 - similarity of two augmented views of a frame).
# The policy's backbone M_repr is trained by PPO and the IDM; the reward network is CRL's own
# encoder and projection, trained only by its InfoNCE. That is the paper's Algorithm 1 ("update
# M_repr with L_IDM, pi with L_PPO, the reward network r(o) with L_reward"), and its appendix says
# CRL-ALP learns "without including any form of contrastive loss". The views are the original CRL
# code's, as in crl.yaml. The reward is centred (issue 11, see crl.yaml).
# With the InfoNCE training the shared backbone instead (crl_alp_original: reward.encoder=shared),
# the reward paid 10-25 % more or less after "forward" depending on the seed, and the policy
# collapsed to "forward" on most cpu-scale runs (docs/baselines.md, "Why crl_alp drifts").
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
idm: {enabled: true, encoder: policy}
reward:
  type: crl
  encoder: own
  views: {crop_scale: [0.3, 1.0], jitter: 1.2, jitter_p: 0.8, greyscale: 0.2}
ppo: {normalize_rewards: centered}
