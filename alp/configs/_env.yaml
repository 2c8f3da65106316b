# The environment of shared/protocol.md; every experiment config inherits it with `base: _env`.
env:
  scenes: train          # a split name (train, test) or a list of wad:MAP
  resolution: 160x120    # ViZDoom's screen sizes: 160x120, 256x192, 320x240, ...
  obs_size: null         # WxH to resize the RGB observation to (needs labels: false), e.g. 128x72
  labels: true           # depth, instance masks and boxes in info (never shown to the policy)
  max_steps: 512         # episode length in agent steps
  forward_units: 16.0    # map units per forward step (~0.5 m at 32 units per metre)
  turn_degrees: 30.0
  min_box_side: 0.05     # drop masks whose box side is under this share of the image side
  min_fill: 0.30         # ... or whose mask covers under this share of its box
  start_min_instances: 0 # redraw an episode's start pose until its view holds this many labelled instances (0: uniform)
scales:
  # shared/protocol.md: the paper scale renders RGB at 256x192 (ViZDoom's nearest to the paper's
  # 256x256); the small scales keep 160x120
  paper: {env: {resolution: 256x192}}
