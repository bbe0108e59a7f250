# @package _global_
# The quick start (`make run`): both stages on 16x16, data and evaluation included: 1-3 minutes
# on 2 CPU cores (about 1 idle, 2-3 beside two training jobs). VIN gets 8 epochs of 5000 maps (~5000 Adam steps,
# ~99 % test accuracy), HJ-VIN one epoch on top of it; small val/test/detour splits keep the rollouts cheap.
# Short training leaves this VIN far less safe on detours than the paper-scale one (case1).
name: quickstart
data:
  n_val: 100
  n_test: 200
  n_detour: 200             # ~280-300 detour starts under the default 16x16 criterion
trainer:
  max_epochs: 8
stage2:
  max_epochs: 1
eval:
  splits: [test, detour]
  image_maps: 0
