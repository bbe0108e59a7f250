# @package _global_
# recipe=thesis: the papers' start, with nothing of the map or the moves in any initial weight:
# the value kernel w at zeros and q, h, r and the head fc at PyTorch's random init (the public
# PyTorch VIN's), with 20 Q channels and a 1x1 h. What makes it learn is the curriculum (optim.curriculum:
# the training states enter by hop distance to the goal, near ones first, over the first 20 of
# 45 epochs), a schedule of the loss, not a weight, and the Q channels to spare
# (docs/method.md#recipes). Stage 2: 30 epochs at the stage-1 lr on every state.
# HJ-VIN's margin is calibrated from the VIN's own reward and value (no label read); planner
# hjvin_obs fits it to the obstacle channel instead, hjvin_lit is the literal l = theta * R.
recipe: thesis
model:
  # 20 Q channels, twice the public VIN's 10: with 10 for 8 moves the random head put two pairs
  # of moves on shared channels on seeds 3 and 9, whose VINs then planned badly or marked each
  # obstacle a cell off; with 20, 9 seeds of 10 learn 8 distinct moves (seed 9's channels read
  # 6 neighbours, and its margin fails as seed 3's did; docs/results/learning.md)
  l_q: 20
  # h as a 1x1 conv: R of a cell read from that cell alone. With the public VIN's 3x3 h, a
  # reward shifted by one cell and a value kernel shifted back plan alike, and seed 9's VIN
  # (and seed 3's with 10 channels) learned exactly that: a margin a cell off the obstacles.
  # With 1x1 the margin can only be off if R does not tell obstacles from free cells at all.
  # Chosen on seed 9; on seeds 0-9 at 16x16 every margin was then exact (docs/results/learning.md)
  h_kernel: 1
  w_init: zeros
  reward_init: default
  fc_init: random
  margin_reward: no_goal  # the margin from R of the map without its goal: an obstacle by the goal cannot inherit its reward
  calibration:
    source: reward    # HJ-VIN's margin from the VIN's own reward and value, no obstacle label read
optim:
  curriculum: 20
  # a VIN whose best validation accuracy is under 99 % after its 45 epochs is trained again from a
  # fresh init under seed + 1000, and the better of the two is kept (stage 1 only; a random
  # restart decided on the validation maps; hjvin/imitation/stages.py restart_epochs). At 28x28
  # seeds 3 and 6 ended on a plateau at 96 % validation accuracy (docs/results/learning.md);
  # every VIN over the bar trains as before. A second start that stalls too gets a third (seed +
  # 2000): 28x28 seed 6 stalled on both of its first two
  restart: 45
  restarts: 2
trainer:
  max_epochs: 45
stage2:
  lr: ${optim.lr}
  max_epochs: 30
