# @package _global_
# Calibrated margin with its bias trained too: l = theta * R + b (the zero level set may move).
model:
  zero_level: learned
