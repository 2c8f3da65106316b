# Stage 2, object detection + instance segmentation: Mask R-CNN (FPN) over M_repr.
# The paper (appendix B): ResNet-50, batch 32, lr 0.02, resolution 256, ~120k steps,
# checkpoint picked by validation; here the pick uses a slice held out of the *training* data.
task: detect
init: scratch          # scratch | imagenet | PATH to an `alp pretrain` repr.pt or a compatible state dict
init_file: null        # local ImageNet weights for init=imagenet when they cannot be downloaded
data: null             # training dataset dir (set by --data)
device: auto           # auto | cpu | cuda | cuda:N
torch_threads: 0       # torch CPU threads (0 = torch's default); 1 on a busy shared machine, where
                       # threads spin-waiting for a core make each step up to 10x slower
model:
  arch: resnet50       # resnet18 | resnet34 | resnet50
  width: 1.0           # channel multiplier of the ResNet stages (1.0 = torchvision's)
  norm: bn             # bn | gn
  frozen_bn: false     # freeze BatchNorm statistics and affine (detectron2's default for pretrained bodies)
  fpn_channels: 256
  box_head_dim: 1024   # width of the two-layer box head
  mask_head_channels: 256
  anchor_sizes: [16, 32, 64, 128, 256]   # one per FPN level P2..P6, in pixels after resizing
  aspect_ratios: [0.5, 1.0, 2.0, 4.0]     # height / width; 4: Doom columns, lamps and trees are tall
  min_size: 256        # shorter image side the model resizes to (paper: resolution 256)
  max_size: 341        # longer side cap (4:3 frames)
  rpn_batch_size_per_image: 256
  box_batch_size_per_image: 512
  box_detections_per_img: 100
  box_score_thresh: 0.05
  roi_backward: matmul # RoIAlign's CPU gradient: matmul (alp/downstream/roi_align.py, 1.7-5x faster, equal up to
                       # float rounding) | torchvision (its own backward)
  # RPN proposals kept at test time, per FPN level before NMS and per image after it; null:
  # torchvision's 1000 / 1000. The small scales set 300 (Faster R-CNN's test setting): their
  # 120x160 images have ~6,400 anchors and ~1.6 objects, and 1000 proposals made evaluation
  # 1.9x slower at a lower AP50 (docs/benchmarks.md, "Test-time proposals").
  rpn_pre_nms_top_n_test: null
  rpn_post_nms_top_n_test: null
  # ... and while training (null: torchvision's 2000 / 2000). The RPN and its NMS are ~half of a
  # small-scale step's forward (docs/benchmarks.md); docs/calibration.md measures fewer.
  rpn_pre_nms_top_n_train: null
  rpn_post_nms_top_n_train: null
train:
  batch_size: 32
  lr: 0.02
  momentum: 0.9
  weight_decay: 1.0e-4
  max_steps: 120000
  warmup_steps: 1000
  warmup_factor: 0.001   # lr multiplier at step 0 of the linear warm-up
  schedule: step         # step | cosine | constant
  milestones: [0.67, 0.89]  # step schedule: fractions of max_steps where lr *= gamma
  gamma: 0.1
  hflip: 0.5             # probability of a horizontal flip per image
  filter_empty: true     # train only on images with an instance (detectron2's default); validation keeps all
  clip_grad: 0.0         # max gradient norm; 0 = off
  amp: true              # mixed precision, CUDA only
  bf16: false            # bf16 autocast of the training step on CPUs with native bf16 (amx_bf16 or
                         # avx512_bf16; fp32 elsewhere, with a note): alp/models/precision.py, docs/calibration.md
  val_fraction: 0.1      # share of the training data held out to pick the checkpoint (0 = keep the last)
  val_max_images: 500
  val_every: 5000        # steps between validations (and at the end)
  ckpt_every: 5000       # steps between checkpoints/last.pt writes (and at the end)
  log_every: 20
  workers: 4             # DataLoader worker processes
  seed: 0
eval:
  batch_size: 8
  workers: 2
  backend: pycocotools   # pycocotools | faster_coco_eval
scales:
  smoke:
    torch_threads: 1
    model: {arch: resnet18, width: 0.125, fpn_channels: 32, box_head_dim: 128, mask_head_channels: 32,
            min_size: 120, max_size: 160, anchor_sizes: [8, 16, 32, 64, 128],
            rpn_batch_size_per_image: 128, box_batch_size_per_image: 128,
            rpn_pre_nms_top_n_test: 300, rpn_post_nms_top_n_test: 300}
    train: {batch_size: 2, lr: 0.01, max_steps: 30, warmup_steps: 5, schedule: cosine, clip_grad: 5.0, val_max_images: 8,
            val_every: 0, ckpt_every: 10, log_every: 5, workers: 0}
    eval: {batch_size: 4, workers: 0}
  cpu:
    torch_threads: 1
    model: {arch: resnet18, width: 0.125, fpn_channels: 64, box_head_dim: 256, mask_head_channels: 64,
            min_size: 120, max_size: 160, anchor_sizes: [8, 16, 32, 64, 128],
            rpn_batch_size_per_image: 128, box_batch_size_per_image: 256,
            rpn_pre_nms_top_n_test: 300, rpn_post_nms_top_n_test: 300}
    train: {batch_size: 4, lr: 0.02, max_steps: 800, warmup_steps: 100, schedule: cosine, clip_grad: 5.0, val_max_images: 100,
            val_every: 400, ckpt_every: 200, log_every: 10, workers: 1}
    eval: {batch_size: 8, workers: 1}
  cpu-long:
    # the calibrated recipe (docs/calibration.md): the cpu model, ten times the steps
    torch_threads: 1
    model: {arch: resnet18, width: 0.125, fpn_channels: 64, box_head_dim: 256, mask_head_channels: 64,
            min_size: 120, max_size: 160, anchor_sizes: [8, 16, 32, 64, 128],
            rpn_batch_size_per_image: 128, box_batch_size_per_image: 256,
            rpn_pre_nms_top_n_test: 300, rpn_post_nms_top_n_test: 300}
    train: {batch_size: 4, lr: 0.02, max_steps: 8000, warmup_steps: 100, schedule: cosine, clip_grad: 5.0,
            val_max_images: 400, val_every: 1000, ckpt_every: 500, log_every: 20, workers: 1}
    eval: {batch_size: 8, workers: 1}
  paper: {}
