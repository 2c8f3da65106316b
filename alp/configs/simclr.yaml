# SimCLR on the frames of an rnd_alp run (paper: SimCLR (FrScr); with ssl.init=imagenet and
# ssl.init_file=PATH, SimCLR (FrImgNet)). Two views by CRL's augmentations, projection
# 256 -> 128, temperature 0.07, lr 2.5e-4.
base: _ssl
ssl: {objective: simclr}
