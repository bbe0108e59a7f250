# @package _global_
# h and r start from PyTorch's random init (the public VIN) instead of a per-cell reward.
# A stage-1 ingredient: it changes nothing when stage2.vin_checkpoint supplies the VIN.
model:
  reward_init: default
