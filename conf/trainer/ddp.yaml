# Lightning multi-process training on the CPU: trainer=ddp (gloo backend, spawned processes, so
# Hydra's argv is not re-launched as a new sweep).
defaults:
  - default
devices: 2
strategy: ddp_spawn
