"""The shared I2P skeleton (2D3D-MATR in plain PyTorch) and its parts; baselines in baselines/."""
