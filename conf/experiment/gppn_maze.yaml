# @package _global_
# The GPPN authors' maze benchmark as they measure it (docs/method.md#the-gppn-authors-mazes):
# their mazes (world=gppn_maze: a depth-first maze with random wall removal, NEWS moves), every
# free cell labelled, their split sizes (m15_news_10k: 10 000 / 2000 / 2000 mazes), their K and
# F where our planners have them, and their %Opt / %Suc on every row (gppn_optimal,
# gppn_success) beside this project's. The maze preset's rewards and lambda otherwise.
# python -m hjvin.train -m +experiment=gppn_maze; make tables OUT=outputs/gppn_maze
# Their 25k set: data.n_train=25000 data.n_val=5000 data.n_test=5000 model.k=20
# planner.gppn.net.kernel=11; their 28x28: data.grid_size=28 model.k=56 (with 25k).
# VIN's value kernel is 3x3 here (their best VIN at 10k had F = 5).
defaults:
  - maze
  - override /world: gppn_maze
  - override /planner: [vin, hjvin, gppn_their]   # gppn_their: GPPN at their K = 20, F = 9
name: gppn_maze
data:
  n_train: 10000
  n_val: 2000
  n_test: 2000
  train_labels: all_cells
model:
  k: 30                 # their VIN's K on m15_news_10k
eval:
  splits: [test]
hydra:
  sweeper:
    params:
      data.grid_size: 15   # the maze preset's sweep has 15,28; their 28x28 set is another size
      seed: 0,1,2
