# The public PyTorch VIN's recipe (RMSprop, lr 0.002, eps 1e-6, constant). Tuned for 128-sample
# batches; with batches of whole maps it takes far longer to converge (docs/method.md#training-recipe).
name: rmsprop
lr: 0.002
eps: 1.0e-06
scheduler: none
highway: 0.0          # weight of the highway loss on every intermediate Q_n (hjvin/imitation/highway.py; DT-VIN): 0 off
curriculum: 0          # epochs over which training states enter by hop distance to the goal, near ones first (0: all from the start)
restart: 0             # stage 1: epochs of a second start (a fresh init under seed + 1000, the same schedule; the better start kept) for a planner whose best val/acc is under restart_below (0: none)
restart_below: 0.99
restarts: 1            # ... at most this many further starts (seed + 1000, + 2000, ...), until one ends over the bar
