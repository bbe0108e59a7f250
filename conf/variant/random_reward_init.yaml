# @package _global_
# h and r start from PyTorch's random init (the public VIN) instead of a per-cell reward.
model:
  reward_init: default
