# GPPN (Lee et al. 2018, "Gated Path Planning Networks"): VIN's value-iteration recurrence
# replaced by a convolutional LSTM over the map; an extra baseline, trained from scratch.
# python -m hjvin.train +experiment=paper 'planner=[vin,hjvin,gppn]'
gppn:
  display: GPPN
  role: scratch
  net:
    _target_: hjvin.planners.gppn.GPPN
    k: ${model.k}      # K recurrence steps, as VIN
    l_h: 32            # LSTM channels (the paper: 150, about 7x slower per step on one CPU thread)
    kernel: 7          # F, the conv that carries information between cells (the paper's best, 15x15 8-move mazes)
  optim: {}            # e.g. {lr: 0.001} overrides optim.* for GPPN only
