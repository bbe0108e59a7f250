# One GPU: trainer=gpu. The VI loop then runs as plain torch ops on the device (the compiled numba
# loop is CPU-only, hjvin/planners/vi_loop.py); rollouts and the tables stay on the CPU. Without a
# GPU this is one line, exit 2. Install a CUDA build of torch first (docs/configuration.md, "On a GPU").
defaults:
  - default
accelerator: gpu
devices: 1
num_threads: 0   # torch's default threads for the data and the rollouts
deterministic: warn   # a CUDA op without a deterministic kernel warns instead of stopping the run
                      # (on the CPU every op here has one: default.yaml's true)
