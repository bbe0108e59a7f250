# The Lightning Trainer of both stages, instantiated from this node (_target_). Per planner
# hjvin.train adds max_epochs (a stage-2 planner: stage2.max_epochs), default_root_dir
# (<run>/<planner>), the logger (conf/logger/) and the callbacks (conf/callbacks/).
_target_: lightning.pytorch.Trainer
max_epochs: 30
accelerator: cpu         # cpu, or gpu / cuda where torch sees one (else a one-line error)
devices: 1
strategy: auto
num_threads: 1           # not a Trainer argument: torch threads per job (0: torch default). Small
                         # convs gain nothing from more, and oversubscribed cores slow torch down
                         # 100x: run jobs in parallel instead
vi_threads: 0            # not a Trainer argument: threads of the compiled VI loop (0: num_threads). A job
                         # alone on 2 cores: trainer.vi_threads=2 (1.5-1.8x a 64x64 step, docs/benchmarks.md)
vi_segment: 0            # not a Trainer argument: gradient checkpointing of the VI loop, segments of this
                         # many iterations (0: none). The same numbers in less memory at large K, about
                         # one more forward in time (docs/benchmarks.md#training-at-large-k)
deterministic: true
log_every_n_steps: 50
enable_progress_bar: auto    # auto: a bar on a terminal, one log line per epoch otherwise
limit_train_batches: 1.0
limit_val_batches: 1.0
gradient_clip_val: null
enable_model_summary: false
num_sanity_val_steps: 0  # no validation before the first epoch
