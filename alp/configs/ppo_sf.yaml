# Throughput reference, shaped like a Sample-Factory PPO run: PPO only (no reward model, no IDM,
# no label collection), one epoch over one minibatch per rollout as Sample Factory's defaults.
# Its reward is 0, so it learns nothing useful: it is for `alp bench pretrain`. Its encoder is
# Sample Factory's ViZDoom conv net at 128x72 (~1.3M parameters); the core stays our LSTM 512
# (Sample Factory uses a GRU 512).
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
ppo: {epochs: 1, num_minibatches: 1}
idm: {enabled: false}
reward: {type: none}
collect: {enabled: false}
model: {backbone: {arch: sf_conv}, hidden_size: 512}
scales:  # the scales set a thin ResNet for the other methods; this config keeps its own encoder
  smoke: {model: {backbone: {arch: sf_conv}, hidden_size: 512}}
  cpu: {model: {backbone: {arch: sf_conv}, hidden_size: 512}}
  paper: {model: {backbone: {arch: sf_conv}, hidden_size: 512}}
