# VIN (thesis 3.1, Tamar et al. 2016): trained from scratch by imitation (stage 1).
vin:
  display: VIN
  role: scratch
  net:
    _target_: hjvin.planners.networks.VIN
    k: ${model.k}
    l_h: ${model.l_h}
    h_kernel: ${model.h_kernel}
    l_q: ${model.l_q}
    w_init: ${model.w_init}
    w_form: ${model.w_form}
    reward_init: ${model.reward_init}
    cell_reward: ${model.cell_reward}
    fc_init: ${model.fc_init}
