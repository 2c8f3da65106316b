# Evaluation sets (protocol: Train Split and Test Split): random reachable poses,
# fixed seed, independent of any policy, never used for training.
base: _env
seed: 20221
min_instances: 1   # redraw a pose (same seeded stream) until its view holds this many labelled instances; 0: uniform views
max_draws: 50      # ... at most this many draws per image (the last is kept)
images_per_scene:
  train: 200
  test: 1000
scales:
  smoke:
    images_per_scene: {train: 2, test: 6}
  cpu:
    images_per_scene: {train: 20, test: 100}
  cpu-long:
    # 2,500 images per split: the per-image bootstrap 95 % interval of box AP50 within about
    # +-2 points at the chosen recipe (+-4.6 at 500 images, docs/calibration.md)
    images_per_scene: {train: 100, test: 500}
  paper:
    images_per_scene: {train: 200, test: 1000}
