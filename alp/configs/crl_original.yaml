# CRL with the original code's encoder optimiser as well as its views (Du et al., yilundu/crl;
# docs/baselines.md): Adam lr 1e-5, where `crl` uses 1e-4. For long runs (the paper's millions
# of frames): at cpu scale's 100k frames its InfoNCE stayed at chance (6.2-6.35 over 14 updates).
base: crl
reward: {lr: 1.0e-5}
