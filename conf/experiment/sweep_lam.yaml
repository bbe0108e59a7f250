# @package _global_
# lambda ablation of HJ-VIN (eq. 3.7): python -m hjvin.train -m +experiment=sweep_lam
defaults:
  - paper
name: sweep_lam
hydra:
  sweeper:
    params:
      model.lam: 0.9,0.99,1.0
      seed: 0,1,2
