# The one config tree of hjvin: `python -m hjvin.train`, `python -m hjvin.draw` and
# `python -m hjvin.evaluate` all compose it. Experiments (conf/experiment/) override it.
defaults:
  - data: default
  - world: obstacles        # obstacles (random squares) or maze (perfect mazes): conf/world/
  - model: default
  - planner: [vin, hjvin]   # the planners a run trains, in conf/planner/ (e.g. planner=[vin,hjvin,gppn])
  - trainer: default        # the Lightning Trainer (trainer.max_epochs=..., trainer=ddp)
  - logger: tensorboard     # tensorboard (<run>/tb/) or csv (<run>/csv/): conf/logger/
  - callbacks: default      # checkpoints and the epoch log line; callbacks=[default,early_stopping]
  - optim: adam
  - launcher: basic
  - _self_
  - recipe: prior           # prior (hand-set start: obstacle map and moves in the initial weights) | thesis (the papers' random init): conf/recipe/

seed: 0           # seeds everything (data streams, initialisation, shuffling); 0 is a seed too
name: default     # the run's name; part of its output folder

paths:
  output_dir: outputs

export:           # python -m hjvin.draw export.split=test export.path=FILE.npz
  split: test
  path: null
  with_train: false # also write the training split (arr_0..3), as the public files hold both halves

hydra:
  run:
    dir: ${paths.output_dir}/${run_name:${name}}/${now:%Y-%m-%d_%H-%M-%S_%f}
  sweep:
    dir: ${paths.output_dir}/${run_name:${name}}/multirun_${now:%Y-%m-%d_%H-%M-%S_%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  callbacks:
    sweep_status:  # a multirun exits non-zero when any job did not finish ok
      _target_: hjvin.reporting.run_record.SweepStatus

stage2:
  max_epochs: ${trainer.max_epochs}
  lr: 1.0e-4            # stage 2's learning rate; the recipes set it (conf/recipe/)
  curriculum: 0         # stage 2's optim.curriculum (0: every state from the start: HJ-VIN starts from a trained VIN)
  vin_checkpoint: null  # reuse a stage-1 VIN checkpoint instead of training one
  reuse_vin: true       # reuse the VIN an earlier run trained under the same stage-1 config and data (the index below)
  vin_cache: ${data.dir}/stage1  # the stage-1 cache: <key>.json names the run and checkpoint (hjvin/imitation/reuse.py)
eval:
  splits: [test]        # which of test, detour to evaluate on after training
  untrained: true       # also evaluate every planner as its training starts (rows <planner>@init, "VIN, untrained")
  monitor_splits: []    # test / detour evaluated after every epoch too (TensorBoard monitor/*; not used to pick checkpoints)
  plan_sizes: []        # after training, also evaluate eval.splits at other sizes / K: [{grid_size: 28, k: 36, max_maps: 200}, ...]
                        # (k: default the size's K; max_maps: caps data.n_test / n_detour there; rows record grid_size and k)
  horizon_factor: 2.0   # rollout horizon = factor x expert path length (public VIN: 2)
  slip: 0.0             # the world's slip (not model.backup_slip, the slip a planner assumes): probability in [0, 1] that an executed move slips 45 degrees to either side (half each); 0: deterministic
  slip_samples: 32      # Monte Carlo rollouts per start when slip > 0 (seeded by seed and split); rows add *_se over starts
  slips: []             # the slip sweep: also evaluate eval.splits under these slips (rows record slip; +experiment=slip)
  shield: null          # also evaluate every planner under an HJ-VIN's safety filter: margin | safety | robust | risk
                        # (rows <planner>+shield, "VIN + filter"; docs/method.md#the-safety-filter)
  shield_from: null     # ... the HJ-VIN whose safety value filters (null: the first of the run)
  image_maps: 4         # fixed validation maps drawn to TensorBoard each epoch
  checkpoint: null      # python -m hjvin.evaluate eval.checkpoint=PATH (a vin/ or hjvin/ *.ckpt)
  run: null             # ... or eval.run=RUN_DIR: every planner of a training run, under the run's own config
  allow_unfinished: false # evaluate an interrupted or failed run (or one without a record) too; the record says so
  npz: null             # ... eval.npz=FILE.npz evaluates on a VIN-format file instead of a split
  npz_part: test        # which half of the .npz: test (arr_4..7) or train (arr_0..3)
