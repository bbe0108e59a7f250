# @package _global_
# recipe=prior (the default): a hand-set start that encodes the obstacle map and the moves in the
# initial weights. The VI module starts as exact value iteration (w_init=shift: channel a reads
# the cell move a leads to), the reward as -10 on obstacles (reward_init=obstacle), the head as
# the greedy policy (fc_init=identity), and stage 2 at 1e-4 keeps HJ-VIN near that start. The
# untrained rows (eval.untrained) show what this start alone scores: most of the trained result.
# recipe=thesis is the papers' random init (docs/method.md#recipes).
recipe: prior
model:
  w_init: shift
  reward_init: obstacle
  fc_init: identity
stage2:
  lr: 1.0e-4            # a fresh Adam at the stage-1 lr throws the transferred HJ-VIN far from its VIN (docs/method.md#two-stage-training)
