# @package _global_
# HJ-VIN ingredients, one at a time (conf/variant/): python -m hjvin.train -m +experiment=ablation
defaults:
  - paper
name: ablation
hydra:
  sweeper:
    params:
      +variant: calibrated,thesis_margin,learned_zero_level,reach_avoid,no_failure_padding,lam_anneal
      seed: 0,1,2
