# CRL-ALP with the original CRL code's encoder settings (see crl_original.yaml): views of crop
# scale (0.3, 1), colour jitter 1.2 and greyscale 0.2, and the reward optimiser's lr 1e-5.
base: crl_alp
reward:
  lr: 1.0e-5
  views: {crop_scale: [0.3, 1.0], jitter: 1.2, jitter_p: 0.8, greyscale: 0.2}
