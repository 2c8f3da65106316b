# Ablation: the same RND exploration as RND-ALP, but the representation is a separate backbone
# trained only by IDM on that exploration's rollouts (no PG gradient reaches it).
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: idm}
idm: {enabled: true, encoder: own}
reward: {type: rnd, encoder: policy}
