# The recipe retuned for batching by map (docs/method.md#training-recipe): Adam, lr 0.005 decayed to 0
# by a cosine over the run. With 8 maps per batch (~625 steps per epoch) it reaches 95 % test
# accuracy on 16x16 within 10 epochs.
name: adam
lr: 0.005
eps: 1.0e-06
scheduler: cosine     # cosine (per step, to 0 at the end) | none
highway: 0.0          # weight of the highway loss on every intermediate Q_n (hjvin/imitation/highway.py; DT-VIN): 0 off
curriculum: 0          # epochs over which training states enter by hop distance to the goal, near ones first (0: all from the start)
restart: 0             # stage 1: epochs of a second start (a fresh init under seed + 1000, the same schedule; the better start kept) for a planner whose best val/acc is under restart_below (0: none)
restart_below: 0.99
restarts: 1            # ... at most this many further starts (seed + 1000, + 2000, ...), until one ends over the bar
