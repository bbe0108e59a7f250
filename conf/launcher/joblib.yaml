# @package _global_
# Parallel local jobs. Each job uses trainer.num_threads torch threads (1), so n_jobs x threads
# stays within the cores: set n_jobs to the number of cores.
defaults:
  - override /hydra/launcher: joblib
hydra:
  launcher:
    n_jobs: 2
    backend: loky
trainer:
  num_threads: 1
