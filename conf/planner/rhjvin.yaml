# Robust HJ-VIN: HJ-VIN with the safety backup played against the slip (net.backup=robust:
# each move's Q is the worst of its outcomes' under model.backup_slip, the slip the planner
# assumes; hjvin/planners/networks.py HJValueIteration), built
# from the same stage-1 VIN as HJ-VIN. python -m hjvin.train 'planner=[vin,hjvin,rhjvin]'
defaults:
  - hjvin@rhjvin
  - _self_
rhjvin:
  display: Robust HJ-VIN
  net:
    backup: robust
