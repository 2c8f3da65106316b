# Random exploration: uniform actions, no learning; the representation is the randomly initialised backbone.
base: _pretrain
method: {policy: random, representation: policy}
idm: {enabled: false}
reward: {type: none}
