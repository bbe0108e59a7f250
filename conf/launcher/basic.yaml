# @package _global_
# Jobs one after another in this process (Hydra's basic launcher).
defaults:
  - override /hydra/launcher: basic
