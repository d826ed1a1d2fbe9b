"""Training AFNet: its data (`training_data`: a TrainConfig's data section -> training
windows and validation sequences), three-frame samples (`samples`), augmentation, the
training engine, one step of the depth stages (`training_step`) and of the matching stage
(`matching_stage`), weights from another checkpoint (`weight_transfer`), the validations'
history (`history`), validation (`validation`) and the resumable run (`trainer.Trainer`)."""
