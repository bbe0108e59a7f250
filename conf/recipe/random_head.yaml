# @package _global_
# recipe=random_head: the prior before the policy head started as value iteration's greedy
# policy: fc from PyTorch's random init (the public VIN's), and stage 2 restarted at the stage-1
# learning rate. The results pages measured before that change (docs/results/, commits before it)
# ran with these.
defaults:
  - prior
  - _self_
recipe: random_head
model:
  fc_init: random
stage2:
  lr: ${optim.lr}
