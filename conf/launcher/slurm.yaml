# @package _global_
# SLURM through hydra-submitit-launcher: launcher=slurm hydra.launcher.partition=NAME
defaults:
  - override /hydra/launcher: submitit_slurm
hydra:
  launcher:
    partition: null
    timeout_min: 60
    cpus_per_task: 2
    mem_gb: 8
    tasks_per_node: 1
    nodes: 1
    gpus_per_node: 0
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
trainer:
  num_threads: 2
