# @package _global_
# The slip sweep: VIN, HJ-VIN and the robust HJ-VIN (planner rhjvin, model.backup=robust) trained
# once per seed at 16x16 on the deterministic expert, then evaluated on test and detour without
# slip and under slip p = 0.05, 0.1, 0.2, beside the expert and the exact robust oracle.
# Every planner is also rolled out under HJ-VIN's risk filter (eval.shield=risk: progress on its
# safe map, least slip risk first; docs/method.md#the-safety-filter), rows "<planner> + filter".
# Train on a slip-aware expert's labels with data.expert=max_reach data.expert_slip=0.1
# (docs/method.md#experts-that-know-the-dynamics).
# python -m hjvin.train -m +experiment=slip; make tables (the slip table); make figures
defaults:
  - paper
  - override /planner: [vin, hjvin, rhjvin]
name: slip
eval:
  slips: [0.05, 0.1, 0.2]
  shield: risk
