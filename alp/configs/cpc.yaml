# CPC on the frames of an rnd_alp run: positives within 4 steps of the same episode,
# negatives from the other environments; projection and forward prediction MLPs 256 -> 128.
base: _ssl
ssl: {objective: cpc}
