# CRL baseline: separate networks; the representation is the contrastive encoder, trained only by InfoNCE,
# while the policy maximises the contrastive loss (reward 1 - similarity of two views).
# The reward is centred as well as divided by its running std (issue 11): 1 - sim is positive
# on every frame, and left uncentred its offset swamps the advantages and the policy spins.
base: _pretrain
method: {policy: learned, pg_to_backbone: true, representation: reward}
idm: {enabled: false}
reward: {type: crl, encoder: own}
ppo: {normalize_rewards: centered}
