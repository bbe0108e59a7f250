# @package data
# Perfect mazes (world=maze; docs/method.md#mazes): one-cell corridors and walls carved by a
# randomised depth-first search on the odd lattice, as in the GPPN paper's maze benchmark
# (15x15 and 28x28: data.grid_size=15). An even size carves the odd size below it and leaves
# the last row and column wall. The goal is a uniform free cell.
# data.max_obstacles and data.max_obstacle_size stay in the config but mean nothing here: they
# are not part of a maze split's cache key.
world: maze
# No corner cutting, as the GPPN benchmark moves: with it, a diagonal move could squeeze between
# two wall cells through a corner of a corridor. Without it no diagonal move is ever possible in
# a maze (every 2x2 block holds an (even, even) wall cell), so the 8 moves act as 4 and Q has
# their 4 channels (model.l_q follows the world's usable moves, hjvin/worlds/mazes.py).
corner_cutting: false
