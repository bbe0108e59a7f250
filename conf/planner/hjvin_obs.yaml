# HJ-VIN whose margin is fitted to the input's obstacle channel: the calibration reads the
# training maps' obstacles as the failure set that HJ analysis assumes known (a declared variant;
# at test time its margin reads the learned reward only), through a 5x5 kernel on R fitted to
# them (calibration source fitted: a VIN's R may mark obstacles one cell off). Built from the
# same stage-1 VIN as HJ-VIN. python -m hjvin.train 'planner=[vin,hjvin,hjvin_obs]'
defaults:
  - hjvin@hjvin_obs
  - _self_
hjvin_obs:
  display: "HJ-VIN (privileged: margin fitted to the obstacle map)"
  transfer:
    source: fitted
