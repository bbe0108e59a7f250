# @package _global_
# Mazes: VIN, HJ-VIN and GPPN trained and evaluated on perfect mazes (world=maze) at 15x15 and
# 28x28, the GPPN paper's sizes, with K = 6 x size (90, 168: a perfect maze's paths are long;
# hjvin/config.py k_for_maze), 3 seeds, the paper recipe otherwise.
# Every row adds %Opt and %Suc over every free cell (optimal_all, success_all).
# python -m hjvin.train -m +experiment=maze; make tables OUT=outputs/maze
# (GPPN is about 8x slower per epoch than VIN on one CPU thread: 'planner=[vin,hjvin]' leaves it out;
# docs/results/mazes.md's GPPN rows ran 'planner=[gppn]' planner.gppn.net.k=30 trainer.max_epochs=20 at 15x15 and
# planner.gppn.net.k=56 trainer.max_epochs=10 at 28x28, for time)
defaults:
  - paper
  - override /world: maze
  - override /planner: [vin, hjvin, gppn]
name: maze
data:
  grid_size: 15   # a single run; the sweep sets 15 and 28
model:
  fc_init: random   # a wall costs -1000 here: an identity head's logits would start ~1000 apart and the loss blow up
  k: ${k_for_maze:${data.grid_size}}
  # A maze has no diagonal move (no corner cutting), so the VI module's Q has the 4 straight moves
  # (model.l_q follows the world: 4 here), and a wall costs more than any detour: with these the
  # shift init is exact value iteration on the maze (docs/method.md#mazes).
  cell_reward: [-1000.0, 1.0, -0.5]
  # HJ-VIN's discounted backup adds (1 - lam) l a step, about 9 on free cells at these reward
  # scales against a step reward of about -1: at lam = 0.99 stage 2 started at 52 % validation
  # accuracy on two seeds of three and never recovered; at 0.9999, 99.9 % (docs/method.md#mazes)
  lam: 0.9999
hydra:
  sweeper:
    params:
      data.grid_size: 15,28
      seed: 0,1,2
