# @package _global_
# Case II (thesis 4.2, Table 4.2): the same training as case1, evaluated on the detour set.
defaults:
  - case1
name: case2
eval:
  splits: [detour]
