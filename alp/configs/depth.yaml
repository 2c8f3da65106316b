# Stage 2, depth estimation: encoder-decoder with M_repr as encoder, output in metres.
# The paper (appendix B): ViT-B/16 encoder, transformer decoder (8 heads, 6 layers),
# AdamW lr 1e-4, cosine annealing, 10 epochs.
task: depth
init: scratch          # scratch | imagenet | PATH to an `alp pretrain` repr.pt or a compatible state dict
init_file: null        # local ImageNet weights for init=imagenet when they cannot be downloaded
data: null             # training dataset dir (set by --data)
device: auto           # auto | cpu | cuda | cuda:N
torch_threads: 0       # torch CPU threads (0 = torch's default); 1 on a busy shared machine, where
                       # threads spin-waiting for a core make each step up to 10x slower
image_size: [192, 256] # [H, W] the network sees; predictions are resized back to each image's size
model:
  arch: vit_b_16       # vit_b_16 | resnet18 | resnet34 | resnet50
  width: 1.0           # ResNet channel multiplier (ViT: must stay 1.0)
  norm: bn             # ResNet norm: bn | gn
  input_pool: false    # ResNet: M_repr's 2x2 average pool of the input (as in pretraining)
  decoder_channels: 128  # ResNet decoder width
  vit_image_size: 224    # ViT input side (its position embeddings are fixed)
  vit_decoder_dim: 512
  vit_decoder_heads: 8
  vit_decoder_layers: 6
  init_depth: 3.0      # initial output (metres) before the training mean is measured
  channels_last: true  # ResNet: run the model channels-last (faster on CPUs); false: the default layout
train:
  loss: l1             # l1 | l2 | silog (scale-aware log loss)
  batch_size: 32
  lr: 1.0e-4
  weight_decay: 0.01
  epochs: 10
  max_steps: null      # overrides epochs when set
  warmup_steps: 500
  warmup_factor: 0.001
  schedule: cosine     # cosine | step | constant
  milestones: [0.67, 0.89]
  gamma: 0.1
  hflip: 0.5
  clip_grad: 1.0
  amp: true
  bf16: false          # as detect.yaml's
  val_fraction: 0.1
  val_max_images: 500
  val_every: 2000
  ckpt_every: 2000
  log_every: 20
  workers: 4
  seed: 0
eval:
  batch_size: 16
  workers: 2
scales:
  smoke:
    torch_threads: 1
    image_size: [120, 160]
    model: {arch: resnet18, width: 0.125, decoder_channels: 32}
    train: {batch_size: 4, lr: 2.0e-3, max_steps: 30, warmup_steps: 5, val_max_images: 8, val_every: 0,
            ckpt_every: 10, log_every: 5, workers: 0}
    eval: {batch_size: 8, workers: 0}
  cpu:
    torch_threads: 1
    image_size: [120, 160]
    model: {arch: resnet18, width: 0.125, decoder_channels: 64}
    train: {batch_size: 8, lr: 1.0e-3, max_steps: 1500, warmup_steps: 50, val_max_images: 100, val_every: 500,
            ckpt_every: 250, log_every: 10, workers: 1}
    eval: {batch_size: 16, workers: 1}
  cpu-long:
    torch_threads: 1
    image_size: [120, 160]
    model: {arch: resnet18, width: 0.125, decoder_channels: 64}
    train: {batch_size: 8, lr: 1.0e-3, max_steps: 6000, warmup_steps: 50, val_max_images: 400, val_every: 1000,
            ckpt_every: 500, log_every: 20, workers: 1}
    eval: {batch_size: 16, workers: 1}
  paper: {}
