# @package _global_
# A hyperparameter search with Optuna (hydra-optuna-sweeper, the `search` extra): a TPE search
# over the stage-1 lr, K and HJ-VIN's lambda. Each trial is one training run; the objective is
# what `python -m hjvin.train` returns, the best validation accuracy of the run's last planner
# (HJ-VIN): no test or detour number is ever searched on. Trials land in the sweep's folder like
# any multirun job, and `make tables OUT=<sweep>` tabulates them.
#   python -m hjvin.train -m +experiment=quickstart +hparams_search=vin_optuna
#   python -m hjvin.train -m +experiment=smoke +hparams_search=vin_optuna hydra.sweeper.n_trials=3
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe
name: vin_optuna
hydra:
  sweeper:
    direction: maximize
    study_name: vin_optuna
    storage: null
    n_trials: 12
    n_jobs: 1
    sampler:
      seed: 0
    params:
      optim.lr: tag(log, interval(0.001, 0.02))
      model.k: choice(10, 15, 20)
      model.lam: choice(0.9, 0.95, 0.99)
