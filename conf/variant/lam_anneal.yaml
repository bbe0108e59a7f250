# @package _global_
# lam annealed from model.lam_start toward model.lam (gap to 1 halves every lam_halving_steps).
model:
  lam_schedule: anneal
  lam: 0.999
