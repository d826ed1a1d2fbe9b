"""Training AFNet: its data (`training_data`: a TrainConfig's data section -> training
windows and validation sequences), three-frame samples (`samples`), augmentation, the
training engine, validation (`validation`) and the resumable run (`trainer.Trainer`)."""
