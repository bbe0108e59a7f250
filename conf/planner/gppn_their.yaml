# GPPN at the GPPN authors' m15_news_10k setting (K = 20, F = 9): the planner +experiment=gppn_maze
# trains. A planner of its own so that 'planner=[vin]' under that preset leaves GPPN out cleanly
# (a preset that set planner.gppn.net.* would leave a half node behind).
defaults:
  - gppn
  - _self_
gppn:
  net:
    k: 20
    kernel: 9
