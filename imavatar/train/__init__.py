"""Training: checkpoints, scalar logging and the training loop."""
