# @package planner.hjvin
# HJ-VIN (thesis 3.3): built from the stage-1 VIN (h, r loaded and frozen, the margin calibrated
# from its statistics), then trained by imitation (stage 2: stage2.max_epochs at stage2.lr).
display: HJ-VIN
role: transfer
source: vin
net:
  _target_: hjvin.planners.networks.HJVIN
  k: ${model.k}
  l_h: ${model.l_h}
  h_kernel: ${model.h_kernel}
  l_q: ${model.l_q}
  w_init: ${model.w_init}
  w_form: ${model.w_form}
  reward_init: ${model.reward_init}
  cell_reward: ${model.cell_reward}
  fc_init: ${model.fc_init}
  margin: ${model.margin}
  margin_reward: ${model.margin_reward}
  zero_level: ${model.zero_level}
  theta_init: ${model.theta_init}
  backup: ${model.backup}
  backup_slip: ${model.backup_slip}
  shield: ${model.shield}
  corner_cutting: ${data.corner_cutting}
  failure_padding: ${model.failure_padding}
  failure_gap: ${model.failure_gap}
  lam: ${model.lam}
  lam_schedule: ${model.lam_schedule}
  lam_start: ${model.lam_start}
  lam_halving_steps: ${model.lam_halving_steps}
transfer:
  _target_: hjvin.imitation.transfer.RewardTransfer
  transfer_vi: ${model.transfer_vi}
  calibration_maps: ${model.calibration.maps}
  headroom: ${model.calibration.headroom}
  obstacle_level: ${model.calibration.obstacle_level}
  value_quantile: ${model.calibration.value_quantile}
  reward_quantile: ${model.calibration.reward_quantile}
  floor: ${model.calibration.floor}
  source: ${model.calibration.source}
