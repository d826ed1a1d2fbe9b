"""Training AFNet: three-frame samples, augmentation, the training engine."""
