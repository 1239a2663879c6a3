"""The nets, their registry, hyper-parameters and training."""
