# @package _global_
# Tables 4.1 and 4.2 over 3 seeds: `python -m hjvin.train -m +experiment=paper` (make reproduce).
# case1 and case2 train identically, so each job trains once and evaluates on both splits.
defaults:
  - case1
  - override /launcher: joblib
name: paper
eval:
  splits: [test, detour]
trainer:
  enable_progress_bar: false   # parallel jobs: one log line per epoch instead
hydra:
  sweeper:
    params:
      seed: 0,1,2
