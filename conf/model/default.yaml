# VIN (thesis 3.1) and HJ-VIN (thesis 3.3). K and the widths are shared by both networks.
k: ${k_for_grid:${data.grid_size}}  # value-iteration steps K: 10 / 20 / 36 for 8 / 16 / 28
l_h: 150                 # channels of the hidden conv h
l_q: 10                  # channels of Q (l_q)
w_init: shift            # init of q, w: shift (VI module starts as exact value iteration; README) | zeros (public PyTorch VIN) | default
reward_init: obstacle    # init of h, r: obstacle (R starts as a per-cell reward: -10 obstacles, +10 goal, -0.5 free) | default (random)
# --- HJ-VIN only ---
margin: calibrated       # l = theta * R + b from stage-1 statistics | thesis: l = theta * R
zero_level: fixed        # calibrated margin: fixed: l = theta * (R - c), c set once | learned: l = theta * R + b, b trained too
theta_init: 1.0          # theta of the thesis margin
calibration:
  maps: 256              # training maps used to measure stage-1 reward / value statistics
  headroom: 1.25         # l on free cells >= headroom * (value_quantile of non-obstacle V)
  value_quantile: 1.0    # 1.0: the largest value (cells next to the goal must not be clamped)
  obstacle_level: 0.05   # l on obstacles <= -obstacle_level * that level (1.0: symmetric margin)
  floor: true            # clamp l >= -obstacle_level * level (false: l stays linear in R)
backup: safety           # safety: eq. 3.7 | reach_avoid: eq. 3.8 (goal margin g from channel 1)
failure_padding: true    # pad V below min l: leaving the grid is a failure
lam: 0.99                # lambda of eqs. 3.7 / 3.8 (fixed schedule; end value when annealed)
lam_schedule: fixed      # fixed | anneal: lam_t = 1 - (1 - lam_start) * 0.5 ** (step / halving)
lam_start: 0.9
lam_halving_steps: 2000
transfer_vi: true        # stage 2 also starts q, w, fc from the VIN (trainable); h, r frozen
