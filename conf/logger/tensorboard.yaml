# TensorBoard event files under <run>/tb/: one version a planner (tb/vin, tb/hjvin), and the
# run's hyperparameters with its final metrics in tb/hparams. `???`: filled in per planner.
_target_: lightning.pytorch.loggers.TensorBoardLogger
save_dir: ???   # the run folder
name: tb
version: ???    # the planner's name
default_hp_metric: false  # no "hp_metric = -1" HParams session a planner: the run logs one, with its test and detour metrics (<run>/tb/hparams)
