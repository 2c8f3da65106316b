# Evaluation sets (protocol: Train Split and Test Split): random reachable poses,
# fixed seed, independent of any policy, never used for training.
base: _env
seed: 20221
images_per_scene:
  train: 200
  test: 1000
scales:
  smoke:
    images_per_scene: {train: 2, test: 6}
  cpu:
    images_per_scene: {train: 20, test: 100}
  paper:
    images_per_scene: {train: 200, test: 1000}
