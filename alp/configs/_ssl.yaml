# Contrastive baselines on recorded frames (paper section 4, appendix B): no environment, no
# policy; a backbone trained on the frames an exploration run recorded
# (`alp pretrain --config rnd_alp record_frames.enabled=true`), then exported as repr.pt.
# The backbone per scale is _pretrain's, so repr.pt fits the same downstream models.
seed: 0
device: auto            # auto | cpu | cuda
torch_threads: 2
model:
  backbone: {arch: resnet50, width: 1.0, norm: bn, input_pool: true}
data:
  frames: null          # run dir of `alp pretrain ... record_frames.enabled=true` (or its frames/ dir)
  holdout: 0.1          # share of each env's episodes held out for the contrastive accuracy
  max_frames: 1000000   # keep evenly spaced chunks up to this many frames in memory (0: all); 57.6 kB each
ssl:
  objective: simclr     # simclr | cpc
  init: scratch         # scratch | imagenet (simclr only; needs init_file: no weights are downloaded)
  init_file: null       # torchvision-layout ResNet state dict, for init=imagenet
  proj_hidden: 256
  proj_dim: 128
  temperature: 0.07
  pred_hidden: 256      # cpc: forward prediction MLP
  max_offset: 4         # cpc: positives within this many steps of the same episode
  normalize: false      # cpc: score by dot product of unnormalised vectors (paper appendix C)
  negatives: other_envs # cpc: other_envs (the paper's) | other_episodes
optim:
  lr: 2.5e-4            # as ALP's PPO (paper appendix B)
  batch_size: 256
  steps: 100000         # our choice: ~3 passes over 8M recorded frames at batch 256
eval:
  every: 1000           # steps between held-out evaluations (and at the start and the end)
  batches: 8            # fixed held-out batches (same frames, views and offsets every time)
  batch_size: 256
log:
  interval: 10          # steps between TensorBoard writes
  checkpoint_every: 500
  progress: true
scales:
  smoke:
    model: {backbone: {arch: resnet18, width: 0.125}}
    data: {max_frames: 20000}
    optim: {batch_size: 32, steps: 40}
    eval: {every: 20, batches: 4, batch_size: 32}
    log: {checkpoint_every: 20}
  cpu:
    model: {backbone: {arch: resnet18, width: 0.125}}
    data: {max_frames: 50000}
    optim: {batch_size: 64, steps: 3000}
    eval: {every: 250, batches: 8, batch_size: 64}
    log: {checkpoint_every: 250}
  cpu-long:
    model: {backbone: {arch: resnet18, width: 0.125}}
    data: {max_frames: 200000}
    optim: {batch_size: 64, steps: 12000}
    eval: {every: 1000, batches: 8, batch_size: 64}
    log: {checkpoint_every: 500}
  paper: {}
