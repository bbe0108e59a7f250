# @package data
# Rooms joined by doorways (world=rooms; docs/method.md#rooms), in the family of the four-rooms
# benchmark (Sutton, Precup & Singh 1999): the walled grid is cut by random wall lines into rooms
# of random sizes, each line with one or two one-cell doorways at random places, so that every
# free cell reaches every other. The goal is a uniform free cell. Drawn by hjvin/worlds/rooms.py.
# data.max_obstacles and data.max_obstacle_size stay in the config but mean nothing here: they
# are not part of a rooms split's cache key.
world: rooms
# No corner cutting. A doorway is one cell between two wall cells (its jambs). With corner
# cutting a diagonal move could enter or leave a doorway past a jamb's corner, so paths would
# clip the door frames and a doorway would hardly be a bottleneck. Without it a doorway is
# crossed straight. Diagonal moves stay open inside the rooms, so the 8 moves remain 8 (and
# model.l_q its 10 channels, as on obstacle maps).
corner_cutting: false
