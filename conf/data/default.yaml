# Grid worlds and expert demonstrations (docs/method.md#the-grid-world-and-the-expert; thesis ch. 4).
seed: ${seed}
grid_size: 16             # 8 .. 64
n_train: 5000             # domains per split
n_val: 500
n_test: 1000
n_detour: 1000
paths_per_domain: 7       # random starts, one Dijkstra path each
train_labels: paths       # the training states: the paths' cells (VIN's generator), or all_cells: every free cell
                          # that reaches the goal (the GPPN authors' protocol; Dijkstra expert only):
                          # docs/method.md#every-cell-labels
max_obstacles: ${obstacles_for_grid:${data.grid_size}}  # 50 on 16x16 (public PyTorch VIN), same density elsewhere
max_obstacle_size: 2
corner_cutting: true      # diagonal moves between two blocked cells allowed (public VIN)
moves: moore              # the world's moves: moore (the 8 neighbours) | news (the 4 straight ones, the GPPN
                          # benchmark's NEWS: planners keep 8 logits, a diagonal one is never allowed)
tie_break: first          # the expert's move among optimal ones: first (N S E W NE NW SE SW order) or random
                          # (uniform, drawn from the data seed; its paths follow it): docs/method.md#the-tie-rule
expert: dijkstra          # who labels the paths: dijkstra, or an expert that knows slip expert_slip: robust (the
                          # robust oracle's policy) or max_reach (the time-varying max-reach policy, horizon 2x the
                          # Dijkstra path); same maps, starts and traj_steps: docs/method.md#experts-that-know-the-dynamics
expert_slip: 0.0          # the slip p in [0, 1) robust / max_reach plan for (ignored by dijkstra)
max_draws_factor: 200     # give up after this many map draws per wanted map
batch_size: 8             # maps per batch (each with all its labelled states)
dir: ${paths.output_dir}/data   # dataset cache
detour:                   # Case II: start near the goal, expert path a long detour
  max_start_distance: 2   # Chebyshev distance d from start to goal, 1 <= d <= this
  min_ratio: 3            # expert path length (moves) >= min_ratio * d
  min_extra_steps: 6      # ... and >= d + min_extra_steps
