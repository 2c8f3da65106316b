# CRL-ALP with the original CRL code's views (crop scale 0.3-1, colour jitter 1.2, greyscale
# 0.2). At cpu scale (2 seeds, reward.lr=1e-4) its policy collapsed to "forward" (98 % of
# actions) and covered less than random, so `crl_alp` keeps alp's first views
# (docs/baselines.md, "CRL's views").
base: crl_alp
reward:
  views: {crop_scale: [0.3, 1.0], jitter: 1.2, jitter_p: 0.8, greyscale: 0.2}
