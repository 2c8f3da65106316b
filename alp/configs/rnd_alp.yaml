# RND-ALP (ours): one backbone M_repr trained by PPO and IDM; RND reward heads on its detached features.
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
idm: {enabled: true, encoder: policy}
reward: {type: rnd, encoder: policy}
