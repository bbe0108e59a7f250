# The callbacks of every planner's Trainer, instantiated in this order (a stage-2 planner's
# transfer callback, `transfer` in conf/planner/<name>.yaml, comes after them).
# `dirpath: ???`: filled in per planner, <run>/<planner>/checkpoints.
best_checkpoint:   # best.ckpt: the epoch of the highest validation accuracy, what is evaluated
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ???
  filename: best
  monitor: val/acc
  mode: max
  enable_version_counter: false   # one name: a restarted planner overwrites it, never best-v1
last_checkpoint:   # last.ckpt after every epoch, what a resume starts from (Lightning's save_last
                   # writes only when val/acc improves: a resume would repeat epochs)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ???
  filename: last
  save_top_k: 1
  enable_version_counter: false
epoch_summary:     # one log line per epoch (the planner's display name, its metrics, seconds)
  _target_: hjvin.imitation.lit.EpochSummary
