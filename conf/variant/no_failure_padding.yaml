# @package _global_
# Zero padding of V: off-grid cells look borderline safe instead of failed.
model:
  failure_padding: false
