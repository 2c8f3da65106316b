# CRL-ALP (ours): as RND-ALP with the CRL reward (1 - similarity of two augmented views).
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: policy}
idm: {enabled: true, encoder: policy}
reward: {type: crl, encoder: policy}
