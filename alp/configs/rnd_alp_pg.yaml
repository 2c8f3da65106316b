# Ablation: RND-ALP without IDM (the backbone learns from policy gradient only).
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
idm: {enabled: false}
reward: {type: rnd, encoder: policy}
