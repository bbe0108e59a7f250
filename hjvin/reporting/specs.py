"""Which tables (and sweep plots) an experiment has. Every experiment, the runs of one ``name``,
is tabulated on its own, never averaged or swept together with another: Tables 4.1 and 4.2
always (one row group per configuration within it), a sweep table for each key it sweeps and
the ablation table where it is one; the safety, plan-size and slip tables wherever its rows
carry a filter's or a margin's metrics, other grid sizes or other slips.

What an experiment sweeps is declared in SPECS, by its name or by the conf/experiment preset
its runs were started with (``+experiment=sweep_grid name=mine`` is a grid sweep too). An
experiment not declared there sweeps a key only where its runs clearly are that sweep: every
config key that varies among them is a sweep key (SWEEP_KEYS) or follows one; it is an ablation
where every such key is a variant key."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import pandas as pd

from hjvin.reporting.collect import sweeps

# the keys conf/variant/ sets: an ablation's variants
VARIANT_KEYS = ("model.margin", "model.zero_level", "model.backup", "model.failure_padding",
                "model.lam_schedule", "model.reward_init")


@dataclass(frozen=True)
class Spec:
    """An experiment's tables beyond Tables 4.1 and 4.2: ``sweeps``, the keys of SWEEP_KEYS it
    sweeps (a table each, the keys that follow one shown beside it), and ``ablation``, whether
    it compares the variants of VARIANT_KEYS."""

    sweeps: tuple[str, ...] = ()
    ablation: bool = False


# The presets of conf/experiment/ that sweep something (the others are Tables 4.1/4.2 alone)
SPECS = {
    "sweep_grid": Spec(sweeps=("data.grid_size",)),
    "maze": Spec(sweeps=("data.grid_size",)),  # 15x15 and 28x28
    "sweep_k": Spec(sweeps=("model.k",)),
    "sweep_lam": Spec(sweeps=("model.lam",)),
    "ablation": Spec(ablation=True),
}
def declared(experiment: str, presets: Iterable[str | None]) -> Spec | None:
    """The Spec SPECS declares for an experiment: by its name, else by the one preset all its
    runs share; None if neither is declared."""
    if experiment in SPECS:
        return SPECS[experiment]
    presets = set(presets)
    if len(presets) == 1 and (preset := presets.pop()) in SPECS:
        return SPECS[preset]
    return None


def spec_for(experiment: str, presets: Iterable[str | None], runs: pd.DataFrame,
             varying: Sequence[str]) -> Spec:
    """The Spec of one experiment: declared, else read off its ``runs`` (one row per run, the
    config keys as columns) where they clearly are one sweep or one ablation (see the module
    doc), else Tables 4.1 and 4.2 alone."""
    spec = declared(experiment, presets)
    if spec is not None or not varying:
        return spec or Spec()
    found = sweeps(runs, varying)
    if {k for key, follow in found for k in (key, *follow)} == set(varying):
        return Spec(sweeps=tuple(key for key, _ in found))
    if set(varying) <= set(VARIANT_KEYS):
        return Spec(ablation=True)
    return Spec()


def table_sweeps(spec: Spec, rows: pd.DataFrame,
                 varying: Sequence[str]) -> list[tuple[str, list[str]]]:
    """(swept key, the keys that follow it) for each key the spec sweeps that varies in
    ``rows``, in SWEEP_KEYS' order."""
    return [(key, follow) for key, follow in sweeps(rows, varying) if key in spec.sweeps]


def variants(spec: Spec, varying: Sequence[str]) -> list[str]:
    """The variant keys an ablation table shows: those of VARIANT_KEYS that vary."""
    return [k for k in VARIANT_KEYS if k in varying] if spec.ablation else []
