# @package _global_
# A tiny run (8x8, a few hundred maps, 4 epochs): the tests use it.
name: smoke
data:
  grid_size: 8
  n_train: 200
  n_val: 16
  n_test: 32
  n_detour: 16
  detour:               # 8x8 is too small for the 16x16 criterion
    min_ratio: 2
    min_extra_steps: 3
trainer:
  max_epochs: 4
eval:
  splits: [test, detour]
  image_maps: 2
  untrained: false      # the tests that read untrained rows ask for them (eval.untrained=true)
