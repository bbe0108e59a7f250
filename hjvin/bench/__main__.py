"""``python -m hjvin.bench data|train|eval|slip|all``: the pipeline benchmarks (hjvin.bench.pipeline)."""

from hjvin.bench.pipeline import main

main()
