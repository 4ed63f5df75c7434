"""Layer 2: the IMAvatar data format, datasets, ray sampling and the synthetic generator."""
