# @package _global_
# The thesis' literal margin l = theta * R (theta learnable, initialised to model.theta_init).
model:
  margin: thesis
