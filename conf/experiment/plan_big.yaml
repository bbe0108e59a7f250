# @package _global_
# Train small, plan big: `python -m hjvin.train -m +experiment=plan_big` (3 seeds, like paper).
# Each job trains VIN then HJ-VIN at 16x16 (K = 20, the paper recipe) once, and evaluates both
# on test and detour maps of 16x16 (K = 20, the run's own evaluation), 28x28 (K = 36 and 48)
# and 64x64 (K = 80 and 100): the weights are convolutions, only K changes with the map.
# Maps at each size are freshly generated with the data config at that size (max_obstacles
# follows it: 50 / 153 / 800); the detour criterion is the same. 64x64 uses 200 test and 200
# detour maps (max_maps) to stay affordable: about 10 s and 90 s of generation per seed on one
# core (28x28: the full 1000 and 1000, about 60 s for the detour set). Table: make tables
# (plan_sizes).
defaults:
  - paper
name: plan_big
eval:
  plan_sizes:
    - {grid_size: 16, k: 20}   # the run's own: its evaluation already has these rows
    - {grid_size: 28, k: 36}
    - {grid_size: 28, k: 48}
    - {grid_size: 64, k: 80, max_maps: 200}
    - {grid_size: 64, k: 100, max_maps: 200}
