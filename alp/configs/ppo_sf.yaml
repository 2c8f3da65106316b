# Throughput reference, shaped like a Sample-Factory PPO run: PPO only (no reward model, no IDM,
# no label collection), one epoch over one minibatch per rollout as Sample Factory's defaults.
# Its reward is 0, so it learns nothing useful: it is for `alp bench pretrain`.
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
ppo: {epochs: 1, num_minibatches: 1}
idm: {enabled: false}
reward: {type: none}
collect: {enabled: false}
