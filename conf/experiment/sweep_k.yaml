# @package _global_
# K ablation on case1 (both splits): python -m hjvin.train -m +experiment=sweep_k
defaults:
  - paper
name: sweep_k
hydra:
  sweeper:
    params:
      model.k: 10,20,30
      seed: 0,1,2
