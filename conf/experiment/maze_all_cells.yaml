# @package _global_
# The GPPN authors' protocol on 15x15 mazes: every free cell labelled (data.train_labels=all_cells),
# 10 000 or 25 000 training mazes, GPPN at their K = 20; VIN and HJ-VIN as in the maze preset.
# GPPN keeps this project's recipe (Adam 0.005, cosine, 8 maps a batch; l_h 32, F 7): on a 2000-maze
# probe it beat the authors' RMSprop 1e-3 with 32 maps a batch and clipping at 40, and F 11
# (docs/results/mazes.md#gppn-on-the-authors-protocol).
# python -m hjvin.train -m +experiment=maze_all_cells; make tables OUT=outputs/maze_all_cells
# (about 40 minutes a GPPN seed at 10 000 mazes on one CPU core, 95 at 25 000)
# At 25 000 mazes VIN's lr 0.005 blows up on seed 1 (deterministically; clipping only moves it):
# add +planner.vin.optim.lr=0.002 there, which finished on all 3 seeds (docs/results/mazes.md).
defaults:
  - maze
name: maze_all_cells
data:
  n_train: 10000
  train_labels: all_cells
planner:
  gppn:
    net:
      k: 20
hydra:
  sweeper:
    params:
      data.grid_size: 15
      data.n_train: 10000,25000
      seed: 0,1,2
