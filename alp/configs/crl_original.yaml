# CRL with the original code's encoder settings (Du et al., yilundu/crl; docs/baselines.md):
# Adam lr 1e-5 for the contrastive encoder and its views: crop scale (0.3, 1), SimCLR colour
# jitter of strength 1.2 (p 0.8) and greyscale p 0.2, where `crl` uses lr 1e-4, crop
# (0.08, 1) and a saturation-only jitter. Issue 11's hypothesis that these make the reward
# more about novelty and less about the draw of the augmentation.
base: crl
reward:
  lr: 1.0e-5
  views: {crop_scale: [0.3, 1.0], jitter: 1.2, jitter_p: 0.8, greyscale: 0.2}
