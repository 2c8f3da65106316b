# CRL baseline: separate networks; the representation is the contrastive encoder, trained only by InfoNCE,
# while the policy maximises the contrastive loss (reward 1 - similarity of two views).
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: reward}
idm: {enabled: false}
reward: {type: crl, encoder: own}
