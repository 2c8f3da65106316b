# RND baseline: separate networks; the representation is RND's predictor backbone, trained only by the RND loss.
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: reward}
idm: {enabled: false}
reward: {type: rnd, encoder: own}
