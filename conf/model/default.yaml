# Hyperparameters of the VIN family (thesis 3.1, 3.3), wired into conf/planner/*.yaml. K is shared
# by every planner; docs/method.md explains each choice.
k: ${k_for_grid:${data.grid_size}}  # value-iteration steps K: 10 / 20 / 36 for 8 / 16 / 28
l_h: 150                 # channels of the hidden conv h
l_q: 10                  # channels of Q (l_q)
w_init: shift            # init of q, w: shift (VI module starts as exact value iteration) | zeros (public PyTorch VIN) | default
fc_init: random        # init of the policy head fc: random (the public VIN's) | identity (move a's logit is Q channel a: with shift, exact VI)
reward_init: obstacle    # init of h, r: obstacle (R starts as the per-cell reward cell_reward) | default (random)
cell_reward: [-10.0, 1.0, -0.5]  # reward_init=obstacle: R on obstacles, per unit of the goal channel (10 at the goal), on free cells
# --- HJ-VIN only ---
margin: calibrated       # l = theta * R + b from stage-1 statistics | thesis: l = theta * R
zero_level: fixed        # calibrated margin: fixed: l = theta * (R - c), c set once | learned: l = theta * R + b, b trained too
margin_reward: full      # the margin from R (full) | from R of the map without its goal (no_goal: an obstacle next to the goal cannot inherit the goal's reward)
theta_init: 1.0          # theta of the thesis margin
calibration:
  maps: 256              # training maps used to measure stage-1 reward / value statistics
  headroom: 1.25         # l on free cells >= headroom * (value_quantile of non-obstacle V)
  value_quantile: 1.0    # 1.0: the largest value (cells next to the goal must not be clamped)
  obstacle_level: 0.05   # l on obstacles <= -obstacle_level * that level (1.0: symmetric margin)
  floor: true            # clamp l >= -obstacle_level * level (false: l stays linear in R)
  reward_quantile: 0.05  # free cells from this quantile of their R up, obstacles up to 1 - it
backup: safety           # safety: eq. 3.7 | reach_avoid: eq. 3.8 (goal margin g from channel 1) | robust: eq. 3.7 against the slip | expected: under it
backup_slip: 0.1         # the slip probability backup=expected plans with
failure_padding: true    # pad V below min l: leaving the grid is a failure
failure_gap: 1.0         # ... by this much below min(min l, 0)
lam: 0.99                # lambda of eqs. 3.7 / 3.8 (fixed schedule; end value when annealed)
lam_schedule: fixed      # fixed | anneal: lam_t = 1 - (1 - lam_start) * 0.5 ** (step / halving)
lam_start: 0.9
lam_halving_steps: 2000
shield: none             # HJ-VIN's own safety filter, in training and rollouts: none | margin | safety | robust
                         # (docs/method.md#the-safety-filter); eval.shield filters any planner at evaluation
transfer_vi: true        # stage 2 also starts q, w, fc from the VIN (trainable); h, r frozen
