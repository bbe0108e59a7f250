# HJ-VIN with the thesis' literal margin l = theta * R (theta learnable from model.theta_init, no
# bias): the thesis' own form, kept for the comparison (docs/method.md#the-literal-margin).
# python -m hjvin.train 'planner=[vin,hjvin,hjvin_lit]'
defaults:
  - hjvin@hjvin_lit
  - _self_
hjvin_lit:
  display: HJ-VIN (l = θR)
  net:
    margin: thesis
