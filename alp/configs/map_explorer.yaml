# Map-based explorer like ANS (Chaplot et al. 2020) without its learned parts: an occupancy
# map from depth and the true pose, nearest-frontier goals, shortest paths (scikit-image's
# MCP) followed with the same three actions (alp/explore/map_explorer.py). It learns no
# representation (no repr.pt): its labelled dataset is fine-tuned from scratch or ImageNet.
base: _pretrain
method: {policy: map, representation: none}
idm: {enabled: false}
reward: {type: none}
env: {labels: true}     # the explorer reads info["depth"]
explorer:
  cell: 16.0
  hfov: 90.0
  free_range: 192.0
  obstacle_range: 1024.0
  min_obstacle_height: 20.0
  max_obstacle_height: 64.0
  unknown_cost: 2.0
  min_goal_distance: 4
  goal_patience: 64
  lookahead: 3
  heading_tolerance: 20.0
  inflation_cost: 8.0
  visit_goals: true
  visit_radius: 64.0
