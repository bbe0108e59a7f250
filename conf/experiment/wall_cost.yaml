# @package _global_
# The paper protocol with the maze recipe on obstacle maps (docs/method.md#the-wall-cost): an
# obstacle starts at a reward of -1000, below the cost of any detour, so that the stage-1 VIN's
# values do not flow through obstacles; HJ-VIN's backup at lam = 0.9999 adds almost nothing on
# free cells; stage 2 restarts Adam at 1e-4, not at the stage-1 rate. Together they let stage 2
# start from the VIN's policy. python -m hjvin.train -m +experiment=wall_cost data.grid_size=28
defaults:
  - paper
name: wall_cost
model:
  fc_init: random   # an obstacle costs -1000 here: an identity head's logits would start ~1000 apart and the loss blow up
  cell_reward: [-1000.0, 1.0, -0.5]
  lam: 0.9999
