# @package data
# The default world (world=obstacles): random squares on a walled grid, as the public PyTorch VIN
# draws them (docs/method.md#maps): data.max_obstacles squares of side up to data.max_obstacle_size.
# It sets no key: the configs, cache keys and splits are exactly those from before worlds were a
# config group (data.world absent means obstacles). The other world: world=maze.
#
# Density shift, evaluation only: a checkpoint trained at the default density, evaluated on
# denser, freshly generated test maps (the run records data.max_obstacles in its config):
#   python -m hjvin.evaluate eval.checkpoint=PATH data.max_obstacles=80
