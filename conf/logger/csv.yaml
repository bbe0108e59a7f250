# logger=csv: plain CSV files, <run>/csv/<planner>/metrics.csv (and hparams.yaml); no TensorBoard
# events, no maps drawn. `???`: filled in per planner.
_target_: lightning.pytorch.loggers.CSVLogger
save_dir: ???   # the run folder
name: csv
version: ???    # the planner's name
