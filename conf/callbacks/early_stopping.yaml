# callbacks=[default,early_stopping]: also stop a planner's training once the validation
# accuracy has not improved for `patience` epochs (checked after every epoch).
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/acc
  mode: max
  patience: 5
