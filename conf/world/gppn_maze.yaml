# @package data
# The GPPN authors' mazes (world=gppn_maze; docs/method.md#the-gppn-authors-mazes): a randomised
# depth-first maze from room (1, 1), then every interior cell freed with a probability d drawn per
# maze in [0, 1] ("decimation"), the goal a uniform interior cell. Their 15x15 and 28x28
# (data.grid_size=15). Drawn by hjvin/worlds/decimated_mazes.py.
# data.max_obstacles and data.max_obstacle_size stay in the config but mean nothing here.
world: gppn_maze
# Their NEWS mechanism: the 4 straight moves (the planners keep 8 logits, a diagonal one is never
# allowed), so Q has 4 channels. data.moves=moore with data.corner_cutting=true is their Moore.
moves: news
corner_cutting: false
