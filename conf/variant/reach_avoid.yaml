# @package _global_
# Reach-avoid backup (eq. 3.8) with a goal margin g from the goal channel.
model:
  backup: reach_avoid
