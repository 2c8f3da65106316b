# CRL baseline: separate networks; the representation is the contrastive encoder, trained only by InfoNCE,
# while the policy maximises the contrastive loss (reward 1 - similarity of two views).
# The reward is centred as well as divided by its running std (issue 11): 1 - sim is positive
# on every frame, and left uncentred its offset swamps the advantages and the policy spins.
# The views are the original CRL code's (crop scale 0.3-1, colour jitter 1.2, greyscale 0.2):
# with them crl covers more than random on 2 seeds at cpu scale, with alp's first views
# (crop 0.08-1, saturation only) it did not (docs/baselines.md, "CRL's views").
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: reward}
idm: {enabled: false}
reward:
  type: crl
  encoder: own
  views: {crop_scale: [0.3, 1.0], jitter: 1.2, jitter_p: 0.8, greyscale: 0.2}
ppo: {normalize_rewards: centered}
