# Throughput reference, shaped like a Sample-Factory PPO run: PPO only (no reward model, no IDM,
# no label collection). Its reward is 0, so it learns nothing useful: it is for `alp bench pretrain`.
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
idm: {enabled: false}
reward: {type: none}
collect: {enabled: false}
