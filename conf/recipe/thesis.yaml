# @package _global_
# recipe=thesis: the papers' start, with nothing of the map or the moves in any initial weight:
# the value kernel w at zeros and q, h, r and the head fc at PyTorch's random init (the public
# PyTorch VIN's). What makes it learn on every seed is the curriculum (optim.curriculum: the
# training states enter by hop distance to the goal, near ones first, over the first 20 of 45
# epochs), a schedule of the loss, not a weight (docs/method.md#recipes). Stage 2: 30 epochs at
# the stage-1 lr on every state.
# HJ-VIN's margin is calibrated from the VIN's own reward and value (no label read); planner
# hjvin_obs fits it to the obstacle channel instead, hjvin_lit is the literal l = theta * R.
recipe: thesis
model:
  w_init: zeros
  reward_init: default
  fc_init: random
  margin_reward: no_goal  # the margin from R of the map without its goal: an obstacle by the goal cannot inherit its reward
  calibration:
    source: reward    # HJ-VIN's margin from the VIN's own reward and value, no obstacle label read
optim:
  curriculum: 20
trainer:
  max_epochs: 45
stage2:
  lr: ${optim.lr}
  max_epochs: 30
