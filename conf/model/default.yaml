# Hyperparameters of the VIN family (thesis 3.1, 3.3), wired into conf/planner/*.yaml. K is shared
# by every planner; docs/method.md explains each choice.
k: ${k_for_grid:${data.grid_size}}  # value-iteration steps K: 10 / 20 / 36 for 8 / 16 / 28
l_h: 150                 # channels of the hidden conv h
h_kernel: 3              # h's kernel: 3 (the public VIN's: R of a cell reads its 3x3 neighbourhood) | 1 (R of a cell from that cell alone)
# channels of Q (l_q), from the world: one per move its maps can make (channel a is move a, as
# the shift init fills them), plus 2 free channels where all 8 moves are usable: 10 on obstacle
# and rooms maps, 4 in a maze without corner cutting (hjvin/config.py q_channels)
l_q: ${q_channels:${oc.select:data.world,obstacles},${data.corner_cutting},${oc.select:data.moves,moore}}
w_init: shift            # init of q, w: shift (VI module starts as exact value iteration) | zeros (public PyTorch VIN) | default
w_form: free             # the value kernel w: free (any 3x3 weights, as in VIN) | simplex (each channel a distribution over its 9 taps, gain 1)
fc_init: identity      # init of the policy head fc: identity (move a's logit is Q channel a: with w_init=shift the
                        # untrained VIN is value iteration's greedy policy; docs/method.md#initialisation) | random (the public VIN's)
reward_init: obstacle    # init of h, r: obstacle (R starts as the per-cell reward cell_reward) | default (random)
cell_reward: [-10.0, 1.0, -0.5]  # reward_init=obstacle: R on obstacles, per unit of the goal channel (10 at the goal), on free cells
# --- HJ-VIN only ---
margin: calibrated       # l = theta * R + b from stage-1 statistics | thesis: l = theta * R
zero_level: fixed        # calibrated margin: fixed: l = theta * (R - c), c set once | learned: l = theta * R + b, b trained too
margin_reward: full      # the margin from R (full) | from R of the map without its goal (no_goal: an obstacle next to the goal cannot inherit the goal's reward)
theta_init: 1.0          # theta of the thesis margin
calibration:
  maps: 256              # training maps used to measure stage-1 reward / value statistics
  source: obstacles      # which cells are failures there: obstacles (the input's obstacle channel, the failure set HJ
                         # analysis assumes known) | reward (those the VIN's own reward and value mark: no label read)
  headroom: 1.25         # l on free cells >= headroom * (value_quantile of non-obstacle V)
  value_quantile: 1.0    # 1.0: the largest value (cells next to the goal must not be clamped)
  obstacle_level: 0.05   # l on obstacles <= -obstacle_level * that level (1.0: symmetric margin)
  floor: true            # clamp l >= -obstacle_level * level (false: l stays linear in R)
  reward_quantile: 0.05  # free cells from this quantile of their R up, obstacles up to 1 - it
backup: safety           # safety: eq. 3.7 | reach_avoid: eq. 3.8 (goal margin g from channel 1) | robust: eq. 3.7 against the slip | expected: under it
# the slip a planner assumes (not the world's slip, eval.slip, which its rollouts move under):
# backup=expected plans with this probability; backup=robust and the robust filter play against
# its outcomes (a and the two moves 45 degrees either side for any 0 < p < 1)
backup_slip: 0.1
failure_padding: true    # pad V below min l: leaving the grid is a failure
failure_gap: 1.0         # ... by this much below min(min l, 0)
lam: 0.99                # lambda of eqs. 3.7 / 3.8 (fixed schedule; end value when annealed)
lam_schedule: fixed      # fixed | anneal: lam_t = 1 - (1 - lam_start) * 0.5 ** (step / halving)
lam_start: 0.9
lam_halving_steps: 2000
shield: none             # HJ-VIN's own safety filter, in training and rollouts: none | margin | safety | robust | risk
                         # (docs/method.md#the-safety-filter); eval.shield filters any planner at evaluation
transfer_vi: true        # stage 2 also starts q, w, fc from the VIN (trainable); h, r frozen
