# HJ-VIN planning with the expected slip: each move's backup reads (1 - p) Q_a + p/2 (Q_a+ + Q_a-)
# with p = model.backup_slip, the slip the planner assumes (not eval.slip, the world's slip at
# evaluation) (net.backup=expected, hjvin/planners/networks.py HJValueIteration); risk-neutral
# where rhjvin is worst-case. python -m hjvin.train 'planner=[vin,hjvin,rhjvin,ehjvin]'
defaults:
  - hjvin@ehjvin
  - _self_
ehjvin:
  display: Expected-slip HJ-VIN
  net:
    backup: expected
