# Frozen probes (`alp probe REPR --data DIR`): alp's addition, not the paper's. The backbone is
# frozen; linear heads on its features are fitted on DIR (less a held-out share) and scored on
# that share and on each --eval set (alp/downstream/probe.py, docs/stage2.md).
task: probe
seed: 0                # draws the random initialisation of REPR=scratch|random
device: auto           # auto | cpu | cuda | cuda:N (feature extraction; the heads fit on the CPU)
torch_threads: 0       # torch CPU threads (0 = torch's default); 1 on a busy shared machine
model:                 # the backbone of scratch/random; a repr.pt's metadata replaces these unless set here
  arch: resnet50       # resnet18 | resnet34 | resnet50
  width: 1.0
  norm: bn             # bn | gn
  input_pool: true     # M_repr's 2x2 average pool of the input, as in pretraining
features:
  layers: [layer2, layer3, layer4]  # ResNet stages (layer1..layer4) whose maps the probes read
  size: [12, 16]       # [h, w] of the probe grid every map is resized to (bilinear)
  batch_size: 16
  workers: 2           # DataLoader processes reading the PNGs
data:
  holdout: 0.25        # share of --data's images (drawn by image id with split_seed) scored, not fitted on
  split_seed: 0
  max_fit_images: null # at most this many images to fit on (null: all the others)
depth:                 # per-cell linear depth (metres), closed-form ridge regression
  enabled: true
  ridge: [0.01, 0.1, 1.0, 10.0]  # L2 strengths per unit of weight (features standardised); the one of
                       # lowest k-fold cross-validated RMSE on the fit set is used (one value: no choice)
  folds: 5             # cross-validation folds, split by image
presence:              # per-category presence, multi-label logistic regression on pooled features
  enabled: true
  steps: 200           # L-BFGS iterations (full batch)
  weight_decay: 1.0e-3
semantic:              # coarse semantic map (background + 8 categories) at the probe grid, softmax regression
  enabled: true
  steps: 100
  weight_decay: 1.0e-4
  balanced: true       # class weights 1/sqrt(frequency): background holds most cells
scales:
  smoke:
    torch_threads: 1
    model: {arch: resnet18, width: 0.125}
    features: {size: [15, 20], batch_size: 8, workers: 0}
    presence: {steps: 50}
    semantic: {steps: 30}
  cpu:
    torch_threads: 1
    model: {arch: resnet18, width: 0.125}
    features: {size: [15, 20], batch_size: 16, workers: 0}
  cpu-long:
    torch_threads: 1
    model: {arch: resnet18, width: 0.125}
    features: {size: [15, 20], batch_size: 16, workers: 0}
  paper:
    data: {max_fit_images: 1000}  # ResNet-50 maps of 3584 channels at 12x16: 2.6 GB of features per copy
