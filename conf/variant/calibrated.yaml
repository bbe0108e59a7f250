# @package _global_
# The default HJ-VIN: calibrated margin l = theta * (R - c), eq. 3.7, failure padding, fixed lam.
model:
  margin: calibrated
