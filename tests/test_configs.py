"""The config tree itself: every variant and every sweep combination composes and passes
``validate``; experiment files hold only what differs from what they extend; the planners'
constructor defaults agree with the config (so a default lives in one place in effect)."""

from __future__ import annotations

import functools
import inspect
import itertools
from collections.abc import Sequence
from pathlib import Path

import hydra
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, ListConfig, OmegaConf

import hjvin.config  # noqa: F401  (registers the resolvers the config tree uses)
from hjvin.train import validate

CONF = Path(__file__).resolve().parents[1] / "conf"
VARIANTS = sorted(p.stem for p in (CONF / "variant").glob("*.yaml"))
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
PLANNERS = sorted(p.stem for p in (CONF / "planner").glob("*.yaml"))
BASELINE_VARIANTS = {"calibrated"}  # names the default HJ-VIN: the ablation's reference row


def composed(*overrides: str, hydra_config: bool = False) -> DictConfig:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=hydra_config)


@functools.cache
def resolved(*overrides: str) -> dict:
    """The composed config (without the hydra node) as a plain, resolved dict."""
    return OmegaConf.to_container(composed(*overrides), resolve=True)


def leaves(node, prefix: str = "") -> dict[str, object]:
    """Dotted keys of the leaves of a (YAML-loaded or plain) config; a list is one leaf."""
    if isinstance(node, DictConfig):
        node = OmegaConf.to_container(node, resolve=False)
    if not isinstance(node, dict):
        return {prefix: node}
    out = {}
    for key, value in node.items():
        out.update(leaves(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def select(cfg: dict, key: str):
    node = cfg
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return KeyError  # a sentinel no config value equals
        node = node[part]
    return node


def file_body(group: str, name: str) -> dict[str, object]:
    """The keys a config file sets itself (its ``defaults`` list left out)."""
    raw = OmegaConf.to_container(OmegaConf.load(CONF / group / f"{name}.yaml"), resolve=False)
    raw.pop("defaults", None)
    return leaves(raw)


# ---------------------------------------------------------------- variants

@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_composes_validates_and_changes_the_config(variant):
    body = file_body("variant", variant)
    assert body and all(k.startswith("model.") for k in body), body  # HJ-VIN ingredients
    cfg = composed("+experiment=paper", f"+variant={variant}")
    specs = validate(cfg)  # builds every planner's net: a key a constructor rejects fails here
    assert [s.name for s in specs] == ["vin", "hjvin"]
    hjvin_net = next(s for s in specs if s.name == "hjvin").net
    with_it = OmegaConf.to_container(cfg, resolve=True)
    without = resolved("+experiment=paper")
    for key, value in body.items():
        assert select(with_it, key) == value, key  # the variant's value is in the config
        assert hjvin_net[key.removeprefix("model.")] == value, key  # ... and reaches the net
    changed = [k for k, v in body.items() if select(without, k) != v]
    if variant in BASELINE_VARIANTS:
        assert changed == [] and with_it == without  # the reference row is the default config
    else:
        assert changed == list(body), f"{variant} sets {set(body) - set(changed)} to the default"
        assert with_it != without


def test_the_ablation_sweeps_every_hjvin_variant():
    # random_reward_init is a stage-1 ingredient; the others change HJ-VIN only
    cfg = composed("+experiment=ablation", hydra_config=True)
    swept = set(str(cfg.hydra.sweeper.params["+variant"]).split(","))
    assert swept == set(VARIANTS) - {"random_reward_init"}


# ---------------------------------------------------------------- sweep presets

def sweep_params(experiment: str) -> dict[str, str]:
    cfg = composed(f"+experiment={experiment}", hydra_config=True)
    params = OmegaConf.select(cfg, "hydra.sweeper.params")
    return {} if params is None else {str(k): str(v) for k, v in params.items()}


SWEEPS = [e for e in EXPERIMENTS if OmegaConf.select(
    OmegaConf.load(CONF / "experiment" / f"{e}.yaml"), "hydra.sweeper.params") is not None]


def test_sweep_presets_are_found():
    assert {"paper", "ablation", "sweep_k", "sweep_lam", "sweep_grid"} <= set(SWEEPS)


@pytest.mark.parametrize("experiment", SWEEPS)
def test_every_sweep_value_composes_and_validates(experiment):
    """Every value of every sweep axis, in as many jobs as the longest axis has values (job i
    takes each axis' value i, cycling): the fast suite's share of the product below."""
    check_sweep(experiment, every_combination=False)


@pytest.mark.slow
@pytest.mark.parametrize("experiment", SWEEPS)
def test_every_sweep_combination_composes_and_validates(experiment):
    check_sweep(experiment, every_combination=True)


def check_sweep(experiment: str, every_combination: bool) -> None:
    parser = OverridesParser.create()
    axes = []
    for key, value in sweep_params(experiment).items():
        override = parser.parse_override(f"{key}={value}")
        strings = list(override.sweep_string_iterator()) if override.is_sweep_override() \
            else [str(override.value())]
        typed = list(override.sweep_iterator()) if override.is_sweep_override() \
            else [override.value()]
        assert len(strings) == len(value.split(",")) >= 1, (key, value)  # comma-separated lists
        axes.append([(key, s, t) for s, t in zip(strings, typed, strict=True)])
    assert axes, experiment
    combinations = list(itertools.product(*axes))
    assert len(combinations) == functools.reduce(lambda n, a: n * len(a), axes, 1)
    if not every_combination:
        combinations = [tuple(axis[i % len(axis)] for axis in axes)
                        for i in range(max(len(axis) for axis in axes))]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        for combo in combinations:
            overrides = [f"{key}={s}" for key, s, _ in combo]
            cfg = compose("config", overrides=[f"+experiment={experiment}", *overrides])
            assert cfg.name == experiment
            validate(cfg)
            for key, _, value in combo:
                if key == "+variant":  # a config group: its keys are set
                    for k, v in file_body("variant", value).items():
                        assert OmegaConf.select(cfg, k) == v, (combo, k)
                elif key == "shift":  # a group of worlds to evaluate on (test_plan_big)
                    assert OmegaConf.select(cfg, "hydra.runtime.choices.shift", default=value)
                else:
                    assert OmegaConf.select(cfg, key) == value, (combo, key)


def test_grid_sweep_lets_k_and_obstacles_follow_the_size():
    # sweep_grid's comment: K 10 / 20 / 36 for 8 / 16 / 28; 50 obstacles on 16x16, same density
    for size, k in ((8, 10), (16, 20), (28, 36)):
        cfg = resolved("+experiment=sweep_grid", f"data.grid_size={size}")
        assert cfg["model"]["k"] == k
        assert cfg["planner"]["vin"]["net"]["k"] == cfg["planner"]["hjvin"]["net"]["k"] == k
        assert cfg["data"]["max_obstacles"] == round(50 * size * size / 256)


# ---------------------------------------------------------------- experiment files

def parent_overrides(experiment: str) -> list[str]:
    """What composing ``experiment`` adds before its own body: its defaults list (a parent
    experiment, ``override /group: option`` entries), as command-line overrides."""
    raw = OmegaConf.to_container(OmegaConf.load(CONF / "experiment" / f"{experiment}.yaml"))
    out = []
    for entry in raw.get("defaults", []):
        if entry == "_self_":
            continue
        if isinstance(entry, str):
            out.append(f"+experiment={entry}")  # a parent in the same group
        else:
            ((key, option),) = entry.items()
            assert key.startswith("override /"), entry
            out.append(f"{key.removeprefix('override /')}={option}")
    return out


IGNORED = ("name", "hydra", "eval.splits")


def body_keys() -> list:
    cases = []
    for experiment in EXPERIMENTS:
        for key in file_body("experiment", experiment):
            if key in IGNORED or key.startswith(tuple(f"{i}." for i in IGNORED)):
                continue
            cases.append(pytest.param(experiment, key, id=f"{experiment}:{key}"))
    return cases


@pytest.mark.parametrize("experiment,key", body_keys())
def test_experiment_files_hold_only_their_differences(experiment, key):
    value = file_body("experiment", experiment)[key]
    if isinstance(value, str) and value.startswith("${"):  # an interpolation: compare unresolved
        unresolved = OmegaConf.to_container(composed(f"+experiment={experiment}"), resolve=False)
        assert select(unresolved, key) == value
        value = select(resolved(f"+experiment={experiment}"), key)
    assert select(resolved(f"+experiment={experiment}"), key) == value  # the body takes effect
    base = resolved(*parent_overrides(experiment))  # the config without this file's body
    assert select(base, key) != value, (
        f"conf/experiment/{experiment}.yaml sets {key}: {value!r}, the value it has anyway")


def test_parent_overrides_reproduce_the_extended_config():
    # the base used above is right: an experiment that sets nothing itself (but its name and
    # eval.splits) composes to exactly its parent plus those keys
    assert parent_overrides("case2") == ["+experiment=case1"]
    assert parent_overrides("paper") == ["+experiment=case1", "launcher=joblib"]
    base = resolved(*parent_overrides("case2"))
    assert resolved("+experiment=case2") == {**base, "name": "case2",
                                             "eval": {**base["eval"], "splits": ["detour"]}}


# ---------------------------------------------------------------- constructor defaults

def as_plain(value):
    if isinstance(value, ListConfig):
        value = list(value)
    if isinstance(value, Sequence) and not isinstance(value, str):
        return [as_plain(v) for v in value]
    return value


def keyword_defaults(fn) -> dict[str, object]:
    return {name: p.default for name, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}


# planner files that are variants of another: the net arguments they set on purpose
VARIANT_ARGS = {"rhjvin": {"backup": "robust"}, "ehjvin": {"backup": "expected"},
                "hjvin_lit": {"margin": "thesis"}, "gppn_their": {"kernel": 9}}
NODE = {"gppn_their": "gppn"}  # planner files that set another file's node (the planner's name)


@pytest.mark.parametrize("planner", PLANNERS)
def test_constructor_defaults_agree_with_the_config(planner):
    net = resolved(f"planner=[{planner}]")["planner"][NODE.get(planner, planner)]["net"]
    cls = hydra.utils.get_class(net["_target_"])
    params = inspect.signature(cls.__init__).parameters
    args = {k: v for k, v in net.items() if k != "_target_"}
    assert set(args) <= set(params), set(args) - set(params)  # no key the constructor ignores
    defaults = keyword_defaults(cls.__init__)
    shared = set(defaults) & set(args)
    assert shared, planner  # there is something to compare
    differ = {k: (defaults[k], args[k]) for k in shared if as_plain(defaults[k]) != as_plain(args[k])}
    variant = VARIANT_ARGS.get(planner, {})
    assert {k: v for k, (_, v) in differ.items()} == variant, f"{cls.__name__} default vs config: {differ}"


def test_transfer_defaults_agree_with_the_config():
    # RewardTransfer's own defaults, and calibrate_margin's for the keywords it passes on
    from hjvin.imitation.transfer import RewardTransfer, calibrate_margin

    node = resolved()["planner"]["hjvin"]["transfer"]
    assert hydra.utils.get_class(node["_target_"]) is RewardTransfer
    defaults = keyword_defaults(RewardTransfer.__init__) | keyword_defaults(calibrate_margin)
    args = {k: v for k, v in node.items() if k != "_target_"}
    assert set(args) <= set(defaults), set(args) - set(defaults)
    differ = {k: (defaults[k], v) for k, v in args.items() if as_plain(defaults[k]) != as_plain(v)}
    assert differ == {}
