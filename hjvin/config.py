"""Config checks where values enter: one-line errors that name the key, the value and what is
allowed, and the resolver that lets K follow the grid size."""

from __future__ import annotations

import copy
import os
import re
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import wraps
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict

from hjvin.core.compat import before
from hjvin.core.errors import ConfigError
from hjvin.data.every_cell import TRAIN_LABELS
from hjvin.data.splits import EXPERTS, TIE_BREAKS, DataParams
from hjvin.metrics.schema import check_eval_splits
from hjvin.worlds.gridworld import MOVE_SETS, World
from hjvin.worlds.kinds import kind_names, map_kind


def config_tree() -> Path:
    """The Hydra config tree of every entry point: ``conf/`` beside the package in a checkout (or
    an editable install), ``hjvin/conf/`` inside an installed wheel, which carries it there."""
    package = Path(__file__).resolve().parent
    return package / "conf" if (package / "conf" / "config.yaml").is_file() else package.parent / "conf"


CONF = config_tree()


def k_for_grid(grid_size: int) -> int:
    """K from the VIN literature (10 for 8x8, 20 for 16x16, 36 for 28x28), so value iteration
    covers goal-to-any-cell distances; other sizes interpolate (about 1.3 x size)."""
    known = {8: 10, 16: 20, 28: 36}
    return known.get(int(grid_size), int(round(1.3 * int(grid_size))))


def k_for_maze(grid_size: int) -> int:
    """K for perfect mazes: six times the size (90 for 15x15, 168 for 28x28). A perfect maze's
    corridors make its paths far longer than an obstacle map's: on 15x15 test mazes the expert
    needs more than 30 moves from 35 % of the starts (99th percentile 69, longest 89), so the
    GPPN authors' K = 2 x size (their mazes have loops) leaves half the labels out of reach."""
    return 6 * int(grid_size)


def q_channels(world: str, corner_cutting: bool, moves: str = "moore") -> int:
    """``model.l_q`` from the world (``data.world``, ``data.corner_cutting``): Q's channels are the
    moves a map of that kind can make (:meth:`hjvin.worlds.kinds.MapKind.moves`), channel a move
    a, plus the public VIN's 2 free channels where all of the world's moves are usable (10 for
    the 8 moves); a maze without corner cutting has its 4 straight moves and no free channel, so
    the shift init is exact value iteration on it (docs/method.md#mazes). An unknown world gets
    the 8 moves' 10 here; the config check names it."""
    rules = World(corner_cutting=bool(corner_cutting),
                  moves=moves if moves in MOVE_SETS else "moore")  # a bad one: the check names it
    moves = map_kind(world).moves(rules) if world in kind_names() else rules.move_set
    if moves != tuple(range(len(moves))):
        raise ConfigError(f"data.world={world!r}: its usable moves {moves} must come first in the "
                          "action order, where the VI module's channels put them")
    return len(moves) + 2 if len(moves) == rules.n_actions else len(moves)


def obstacles_for_grid(grid_size: int, at_16: int = 50) -> int:
    """50 obstacles on 16x16 (the public PyTorch VIN; ``at_16`` for another density), scaled
    with the area so that every grid size of a sweep has the same obstacle density."""
    return max(1, int(round(int(at_16) * (int(grid_size) / 16) ** 2)))


def run_name(name: Any) -> str:
    """``name`` as a run folder's name (``hydra.run.dir`` reads it through this resolver, so a
    bad one is refused before Hydra makes any folder): one path component, no separator, not
    ``.`` or ``..``, no control character."""
    text = str(name)
    if (not text or text in (".", "..") or "/" in text or "\\" in text
            or any(ord(ch) < 32 for ch in text)):
        raise ConfigError(f"name={text!r}: must be one folder name (no '/', '\\', '..' or "
                          "control characters)")
    return text


def check_argv(argv: list[str], then: Callable[[DictConfig], None] | None = None) -> None:
    """Refuse, with one line and exit 2, before Hydra makes a folder or prints a traceback: a
    ``name=`` that :func:`run_name` refuses, an override of a key the config lacks or a
    ``+key`` it does not read (:func:`check_overrides`), and what ``then``, an entry point's own
    check of the config the command line composes (not for a sweep, ``-m``), refuses."""
    try:
        for word in argv:
            key, sep, value = word.partition("=")
            if sep and key.lstrip("+~") == "name":
                run_name(value)
        cfg = check_overrides(argv)
        if cfg is not None:
            check_interpolations(argv, cfg)
            named = OmegaConf.select(cfg, "name", default=None)
            if named is not None:  # name=${oc.env:HOME} resolves to a path: the same check
                run_name(str(named))
        if then is not None and cfg is not None and not {"-m", "--multirun"} & set(argv):
            then(cfg)
        check_writable(run_root(argv, cfg))
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except OSError as err:  # a full disk, a read-only folder: the run's fault, not the code's
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)


WRITE_CHECK = 64 * 1024  # bytes: more than Hydra's .hydra/*.yaml and the first record


def run_root(argv: list[str], cfg: DictConfig | None) -> Path:
    """Where the command will write: the folder the line names (``hydra.run.dir``, or
    ``hydra.sweep.dir`` for a sweep), else ``paths.output_dir`` (the default folders' root)."""
    sweep = bool({"-m", "--multirun"} & set(argv))
    named = argv_value([a for a in argv if a not in ("-m", "--multirun")],
                       "hydra.sweep.dir" if sweep else "hydra.run.dir")
    if named is not None:
        return Path(named)
    try:
        root = OmegaConf.select(cfg, "paths.output_dir") if cfg is not None else None
    except Exception:  # an interpolation Hydra's runtime fills in
        root = None
    return Path(str(root)) if root else Path("outputs")


def check_writable(folder: Path) -> None:
    """``folder``'s nearest existing ancestor takes a small file, written, synced and removed,
    else an OSError naming the folder: Hydra writes ``.hydra/*.yaml`` before any code of ours
    runs, and a full disk or a read-only folder there was Hydra's traceback."""
    where = folder.absolute()
    while not where.is_dir() and where != where.parent:
        where = where.parent
    probe = where / f".hjvin-write-check-{os.getpid()}"
    try:
        with open(probe, "wb") as f:
            f.write(b"\0" * WRITE_CHECK)
            f.flush()
            os.fsync(f.fileno())
    except OSError as err:
        raise OSError(f"cannot write the run's folder {str(folder)!r} ({where} "
                      f"refuses a {WRITE_CHECK // 1024} KB file: {err.strerror})") from None
    finally:
        probe.unlink(missing_ok=True)


def check_interpolations(argv: list[str], cfg: DictConfig) -> None:
    """An override whose value holds ``${...}`` (Hydra's interpolation) must resolve in the
    config composed, else a one-line ConfigError: ``name=${IFS}`` would otherwise fail inside
    Hydra, in a traceback, once it makes the run's folder name."""
    for word in argv:
        key, sep, value = word.partition("=")
        key = key.lstrip("+~")
        if not sep or "${" not in value or key == "hydra" or key.startswith("hydra."):
            continue
        try:
            OmegaConf.select(cfg, key)
        except Exception as err:
            said = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise ConfigError(f"{word}: does not resolve ({said}); Hydra reads ${{...}} as an "
                              "interpolation (a literal one is written \\${...})") from None


HYDRA_PLAIN = re.compile(r"[A-Za-z0-9_./+@%-]+")  # what Hydra reads unquoted, as it is


def hydra_quoted(text: str) -> str:
    """``text`` as an override's value that Hydra reads back as ``text``: as it is where it
    is plain (ASCII letters, digits, ``_./+@%-``), else in single quotes with each quote, the
    backslashes before a quote or the end, and ``${`` (no interpolation) escaped. A command a
    run prints (its resume) then works for a folder with spaces, quotes or accents."""
    if HYDRA_PLAIN.fullmatch(text):
        return text
    quoted = re.sub(r"(\\*)'", lambda m: 2 * m.group(1) + "\\'", text)
    quoted = re.sub(r"(\\+)$", lambda m: 2 * m.group(1), quoted).replace("${", "\\${")
    return f"'{quoted}'"


@contextmanager
def interruptible() -> Iterator[None]:
    """An entry point's whole command: Ctrl-C or SIGTERM where the run does not catch it itself
    (while Hydra starts, or the config is checked) ends in one line and exit status 130 or 143,
    not a traceback, nor a silent kill that leaves a claimed folder behind; so does one that
    came after the results were complete (:mod:`hjvin.core.finished`), which says so."""
    from hjvin.core.finished import EXIT_CODES, give_back, late_interrupt, noted, on_sigterm, signal_name

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    quiet_writer_threads()
    try:
        yield
    except KeyboardInterrupt as err:
        name = signal_name(err)
        print(f"error: {late_interrupt(name) or f'interrupted by {name}'}", file=sys.stderr)
        sys.exit(EXIT_CODES[name])
    finally:
        give_back(signal.SIGTERM, previous, on_sigterm)
    if noted() is not None:  # a signal that came after the results were complete
        print(f"error: {late_interrupt()}", file=sys.stderr)
        sys.exit(EXIT_CODES[noted()])


def quiet_writer_threads() -> None:
    """A background writer that hits a full disk (TensorBoard's event thread) ends in one line,
    not threading's traceback; the command's own error, when its next write fails, follows."""
    import threading

    shown = threading.excepthook

    def hook(args) -> None:
        if issubclass(args.exc_type, OSError):
            name = args.thread.name if args.thread is not None else "a thread"
            sys.stderr.write(f"warning: {name} (a background writer) stopped: {args.exc_value}\n")
            return  # one write: a line of the main thread's is not cut in two
        shown(args)

    threading.excepthook = hook


def argv_value(argv: list[str], key: str) -> str | None:
    """The value the command line's last override of ``key`` gives, as Hydra reads it (quotes
    removed); None where it gives none, sweeps it (``-m``), or an interpolation fills it in
    (``${...}``: known only inside Hydra). The entry points read their run folder with it
    before Hydra makes one."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    if any(a in ("-m", "--multirun") for a in argv):
        return None
    parser, value = OverridesParser.create(), None
    for word in argv:
        if word.startswith("-") or word.lstrip("+~").partition("=")[0] != key:
            continue
        try:
            override = parser.parse_overrides([word])[0]
        except OverrideParseException:
            return None  # check_argv says what is wrong with it
        given = None if override.is_sweep_override() else override.value()
        value = given if isinstance(given, str | int | float) and not isinstance(given, bool) \
            else None
    return None if value is None or "${" in str(value) else str(value)


# keys no config file sets that the code reads when given (``+data.splits=[test]``), and
# prefixes under which any added key is an argument checked by its own node (a Trainer argument:
# hjvin/imitation/fitting.py checks it against the Trainer's signature)
OPTIONAL_KEYS = ("data.splits", "data.world")
OPTIONAL_PREFIXES = ("trainer.", "logger.", "callbacks.")


def _first_values(argv: list[str]) -> list | None:
    """The command line's overrides, a sweep's first value in place of the sweep, or None when
    the line holds Hydra's own flags (``--help``, ``--cfg``, ``-cn``: Hydra answers those)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    if any(a.startswith("-") and a not in ("-m", "--multirun") for a in argv):
        return None
    words = [a for a in argv if not a.startswith("-")]
    parser, parsed = OverridesParser.create(), []
    for word in words:
        try:
            parsed += parser.parse_overrides([word])
        except OverrideParseException:
            raise ConfigError(f"{word}: not an override Hydra can read (KEY=VALUE; quote a "
                              "value with spaces or ;$()[]{}, e.g. name='a b')") from None
    out = []
    for o in parsed:
        value = (next(iter(o.sweep_string_iterator()), "") if o.is_sweep_override()
                 else o.get_value_element_as_str())
        prefix = {"ADD": "+", "FORCE_ADD": "++", "DEL": "~"}.get(o.type.name, "")
        out.append((o, f"{prefix}{o.key_or_group}" + ("" if o.type.name == "DEL" else f"={value}")))
    return out


def _did_you_mean(word: str, options) -> str:
    import difflib

    close = difflib.get_close_matches(word, [str(o) for o in options], n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


def check_overrides(argv: list[str]) -> DictConfig | None:
    """Compose the config as Hydra will, and refuse in one line (a ConfigError) an override of a
    key that does not exist (Hydra's own message is a paragraph and exit 1), a config group
    option that does not exist, and a ``+key=value`` for a key no config file holds and the code
    does not read (:data:`OPTIONAL_KEYS`): Hydra would add it and the run would ignore it. Each
    says "did you mean" for a near miss. Returns the config composed (a sweep's first values),
    None for a line of Hydra's own flags."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import ConfigCompositionException, MissingConfigException

    items = _first_values(argv)
    if items is None:
        return None
    own = [(o, line) for o, line in items if not _is_hydra(o.key_or_group)]
    hydras, items = [(o, line) for o, line in items if _is_hydra(o.key_or_group)], own
    if not items and not hydras:
        return None
    groups = {d.name for d in CONF.iterdir() if d.is_dir()}
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(CONF), version_base="1.3"):
        try:
            cfg = compose("config", overrides=[line for _, line in items])
        except MissingConfigException as err:
            group = next((g for g in groups if f"'{g}/" in str(err)), None)
            bad = next((line for o, line in items if o.key_or_group.split("@")[0] == group
                        and f"'{group}/{line.partition('=')[2]}'" in str(err)),
                       next((line for o, line in items
                             if o.key_or_group.split("@")[0] == group), ""))
            options = sorted(p.stem for p in (CONF / group).glob("*.yaml")) if group else []
            value = bad.partition("=")[2]
            raise ConfigError(f"{bad}: no such {group} (one of {', '.join(options)})"
                              f"{_did_you_mean(value, options)}" if group else
                              str(err).splitlines()[0]) from None
        except ConfigCompositionException as err:
            text = str(err)
            key = text.split("'")[1] if text.startswith("Could not override '") else None
            if key is None:
                raise ConfigError(text.splitlines()[0]) from None
            line = next((line for o, line in items if o.key_or_group == key), key)
            if key in groups:
                raise ConfigError(f"{line}: {key} is a config group no default names; add it "
                                  f"with +{line.lstrip('+')}") from None
            rest = [ln for o, ln in items if o.key_or_group != key]
            raise ConfigError(f"{line}: the config has no key {key}"
                              f"{_near_key(rest, key)}") from None
        for o, line in items:
            key = o.key_or_group
            if o.type.name not in ("ADD", "FORCE_ADD") or key in groups \
                    or key.split("@")[0] in groups or key in OPTIONAL_KEYS \
                    or key.startswith(OPTIONAL_PREFIXES) or _planner_optim(key, cfg):
                continue
            rest = [ln for other, ln in items if other is not o]
            if o.type.name == "FORCE_ADD" and _has_key(rest, key):  # ++key: an override there
                continue
            raise ConfigError(f"{line}: no config file has {key}, so the run would ignore it"
                              f"{_near_key(rest, key, cfg)}")
        if hydras:
            check_hydra_overrides(items, hydras)
    return cfg


def _is_hydra(key: str) -> bool:
    return key == "hydra" or key.startswith(("hydra.", "hydra/"))


def check_hydra_overrides(items: list, hydras: list) -> None:
    """Refuse in one line an override of Hydra's own config (``hydra.*``, ``hydra/launcher=``)
    that Hydra would refuse with a paragraph: a key it has not, a value of the wrong type, an
    option its group has not."""
    from hydra import compose
    from hydra.errors import ConfigCompositionException, MissingConfigException

    try:
        compose("config", overrides=[line for _, line in [*items, *hydras]],
                return_hydra_config=True)
    except MissingConfigException as err:
        bad = next((line for o, line in hydras
                    if f"'{o.key_or_group}/{line.partition('=')[2]}'" in str(err)), None)
        if bad is None:
            raise ConfigError(str(err).splitlines()[0]) from None
        from hydra.core.global_hydra import GlobalHydra

        group = bad.partition("=")[0].lstrip("+~")
        options = GlobalHydra.instance().config_loader().get_group_options(group)
        known = f" (one of {', '.join(options)})" if options else ""
        raise ConfigError(f"{bad}: Hydra has no such {group.split('/')[-1]}{known}"
                          f"{_did_you_mean(bad.partition('=')[2], options)}") from None
    except ConfigCompositionException as err:
        text = str(err)
        if text.startswith("Could not override '"):
            key = text.split("'")[1]
            line = next((line for o, line in hydras if o.key_or_group == key), key)
            raise ConfigError(f"{line}: Hydra's config has no key {key}") from None
        cause = str(err.__cause__ or "").splitlines()
        merging = text.removeprefix("Error merging override ").splitlines()[0]
        raise ConfigError(f"{merging}: Hydra cannot take this value"
                          + (f" ({cause[0]})" if cause else "")) from None


def _has_key(overrides: list[str], key: str) -> bool:
    """Whether the config composed with ``overrides`` (the command line less one ``++key``)
    has ``key``: ``++`` adds a key where there is none, and overrides it where there is."""
    from hydra import compose

    missing = object()
    try:
        return OmegaConf.select(compose("config", overrides=overrides), key, default=missing) \
            is not missing
    except Exception:
        return False


def _planner_optim(key: str, cfg: DictConfig) -> bool:
    """``planner.<name>.optim.<k>``: one planner's own value of an ``optim`` key (its
    ``optim: {}`` node, which training merges over ``optim``), for a key ``optim`` has."""
    parts = key.split(".")
    return (len(parts) == 4 and parts[0] == "planner" and parts[2] == "optim"
            and OmegaConf.select(cfg, f"planner.{parts[1]}.net") is not None
            and OmegaConf.select(cfg, f"optim.{parts[3]}") is not None)


def _near_key(overrides: list[str], key: str, cfg: DictConfig | None = None) -> str:
    """" (did you mean model.k?)" for the nearest sibling of ``key`` in the config composed
    with ``overrides`` (the others of the command line), or ""."""
    from hydra import compose

    parent, _, leaf = key.rpartition(".")
    try:
        base = compose("config", overrides=overrides)
    except Exception:
        base = cfg
    node = OmegaConf.select(base, parent) if parent and base is not None else base
    if not isinstance(node, DictConfig):
        return ""
    hint = _did_you_mean(leaf, [k for k in node.keys() if k != leaf])
    return hint.replace("mean ", f"mean {parent}.") if parent and hint else hint


for _name, _fn in (("k_for_grid", k_for_grid), ("k_for_maze", k_for_maze),
                   ("q_channels", q_channels),
                   ("obstacles_for_grid", obstacles_for_grid), ("run_name", run_name)):
    if not OmegaConf.has_resolver(_name):
        OmegaConf.register_new_resolver(_name, _fn)


def get(cfg: DictConfig, key: str) -> Any:
    value = OmegaConf.select(cfg, key, throw_on_missing=False)
    if value is None:
        raise ConfigError(f"{key} is missing from the config")
    return value


def check_int(cfg: DictConfig, key: str, lo: int | None = None, hi: int | None = None) -> int:
    value = get(cfg, key)
    if isinstance(value, bool) or not isinstance(value, int) or (
        (lo is not None and value < lo) or (hi is not None and value > hi)
    ):
        bounds = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ConfigError(f"{key}={value!r}: must be an integer {bounds}")
    return value


def check_float(
    cfg: DictConfig, key: str, lo: float, hi: float, lo_open: bool = False
) -> float:
    value = get(cfg, key)
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    ok = ok and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise ConfigError(f"{key}={value!r}: must be a number in {bracket}{lo}, {hi}]")
    return float(value)


def check_choice(cfg: DictConfig, key: str, choices: tuple) -> Any:
    value = get(cfg, key)
    if value not in choices:
        raise ConfigError(f"{key}={value!r}: must be one of {', '.join(map(str, choices))}")
    return value


def check_batches(cfg: DictConfig, key: str) -> float | int:
    """Lightning's ``limit_*_batches``: a fraction in (0, 1] or a count >= 1 (0 trains nothing
    and leaves no checkpoint to resume or evaluate)."""
    value = get(cfg, key)
    ok = isinstance(value, int | float) and not isinstance(value, bool) and (
        (isinstance(value, int) and value >= 1) or (isinstance(value, float) and 0 < value <= 1))
    if not ok:
        raise ConfigError(f"{key}={value!r}: must be a fraction in (0, 1] or a number of batches >= 1")
    return value


def check_bool(cfg: DictConfig, key: str) -> bool:
    value = get(cfg, key)
    if not isinstance(value, bool):  # bool("flase") would be True
        raise ConfigError(f"{key}={value!r}: must be true or false")
    return value


def check_world(cfg: DictConfig) -> str:
    """``data.world``: a map kind of :mod:`hjvin.worlds.kinds`; obstacles when absent
    (conf/world/obstacles.yaml sets no key, so the configs from before the key existed are
    unchanged)."""
    value = OmegaConf.select(cfg, "data.world", default="obstacles", throw_on_missing=False)
    if value not in kind_names():
        raise ConfigError(f"data.world={value!r}: must be one of {', '.join(kind_names())} "
                          "(world=NAME picks that world's config in conf/world/)")
    return value


def check_expert(cfg: DictConfig) -> tuple[str, float]:
    """``data.expert`` and ``data.expert_slip`` (docs/method.md#experts-that-know-the-dynamics):
    dijkstra and 0 where absent, as the configs from before the keys existed ran."""
    expert = OmegaConf.select(cfg, "data.expert", default="dijkstra", throw_on_missing=False)
    if expert not in EXPERTS:
        raise ConfigError(f"data.expert={expert!r}: must be one of {', '.join(EXPERTS)}")
    slip = OmegaConf.select(cfg, "data.expert_slip", default=0.0, throw_on_missing=False)
    if isinstance(slip, bool) or not isinstance(slip, int | float) or not 0 <= slip < 1:
        raise ConfigError(f"data.expert_slip={slip!r}: must be a number in [0, 1)")
    return expert, float(slip)


def train_labels(cfg: DictConfig) -> str:
    """``data.train_labels`` (:mod:`hjvin.data.every_cell`), checked; ``paths`` where the config
    is from before the key."""
    value = OmegaConf.select(cfg, "data.train_labels", default="paths")
    if value not in TRAIN_LABELS:
        raise ConfigError(f"data.train_labels={value!r}: must be one of {', '.join(TRAIN_LABELS)}")
    return value


def data_params(cfg: DictConfig) -> DataParams:
    """Validate the ``data`` node and build the parameters that determine the splits."""
    size = check_int(cfg, "data.grid_size", 8, 64)
    world = check_world(cfg)
    kind = map_kind(world)
    longest = kind.longest_path(size)  # no path on a map of this kind is longer
    expert, expert_slip = check_expert(cfg)
    params = DataParams(
        seed=check_int(cfg, "data.seed", 0),
        grid_size=size,
        n_train=check_int(cfg, "data.n_train", 1),
        n_val=check_int(cfg, "data.n_val", 1),
        n_test=check_int(cfg, "data.n_test", 1),
        n_detour=check_int(cfg, "data.n_detour", 1),
        paths_per_domain=check_int(cfg, "data.paths_per_domain", 1, longest),
        world_kind=world,
        max_obstacles=check_int(cfg, "data.max_obstacles", 0),
        max_obstacle_size=check_int(cfg, "data.max_obstacle_size", 1, size),
        corner_cutting=check_bool(cfg, "data.corner_cutting"),
        moves=(check_choice(cfg, "data.moves", MOVE_SETS) if "moves" in cfg.data
               else before("data.moves")),
        tie_break=check_choice(cfg, "data.tie_break", TIE_BREAKS),
        expert=expert,
        expert_slip=expert_slip,
        detour_max_start_distance=check_int(cfg, "data.detour.max_start_distance", 1, size),
        detour_min_ratio=check_float(cfg, "data.detour.min_ratio", 1.0, 1e6),
        detour_min_extra_steps=check_int(cfg, "data.detour.min_extra_steps", 0),
        max_draws_factor=check_int(cfg, "data.max_draws_factor", 1),
    )
    # a detour criterion longer than any path can never be met, however many maps are drawn
    for key, need in (
        ("data.detour.min_ratio", params.detour_min_ratio),
        ("data.detour.min_extra_steps", 1 + params.detour_min_extra_steps),
    ):
        if need > longest:
            raise ConfigError(
                f"{key}={get(cfg, key)!r}: asks for detours of at least {need:g} moves, but "
                f"no path on a {size}x{size} {kind.noun} has more than {longest}"
            )
    if kind.maps_bound is not None:  # e.g. small mazes are few: distinct maps may not exist
        most = kind.maps_bound(size)
        wanted = params.n_train + params.n_val + max(params.n_test, params.n_detour)
        if wanted > most:
            raise ConfigError(
                f"data.grid_size={size}: at most {most:.0f} distinct {size}x{size} {kind.noun}s "
                f"with a goal exist, but data.n_train + n_val + max(n_test, n_detour) = {wanted} "
                "distinct maps are wanted: use fewer maps or a larger grid")
    return params


def eval_splits(cfg: DictConfig) -> tuple[str, ...]:
    """``eval.splits``: a non-empty list of test, detour."""
    return check_eval_splits(OmegaConf.select(cfg, "eval.splits"), "eval.splits")


def monitor_splits(cfg: DictConfig) -> tuple[str, ...]:
    """``eval.monitor_splits``: a (possibly empty) list of test, detour."""
    return check_eval_splits(OmegaConf.select(cfg, "eval.monitor_splits"), "eval.monitor_splits", True)


HELP_FOOTER = """
Every key, its default and meaning: docs/configuration.md; the presets: conf/experiment/.
Config groups (group=option): {groups}.
Hydra's own flags: --hydra-help; the composed config: --cfg job."""


def answer_help(argv: list[str], text: str) -> None:
    """``--help`` / ``-h`` on a Hydra entry point: what the command does (``text``: a few lines
    and two examples), then where its keys are, instead of Hydra's 200-line template; exit 0."""
    if not {"--help", "-h"} & set(argv):
        return
    groups = ", ".join(sorted(d.name for d in CONF.iterdir() if d.is_dir()))
    print(text.strip() + "\n" + HELP_FOOTER.format(groups=groups))
    sys.exit(0)


def one_line_errors(fn: Callable) -> Callable:
    """Wrap an entry point: a ConfigError or a missing file becomes one line on stderr, exit 2;
    Ctrl-C one line too, exit 130 (its files are written atomically: none is left half-done)."""

    @wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (ConfigError, FileNotFoundError) as err:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)
        except KeyboardInterrupt:
            print("interrupted (SIGINT): no file is left half-written; run it again to go on",
                  file=sys.stderr)
            sys.exit(130)

    return wrapper


# ---------------------------------------------------------------- eval.plan_sizes

PLAN_KEYS = ("grid_size", "k", "max_maps")


@dataclass(frozen=True)
class PlanSize:
    """One entry of ``eval.plan_sizes``: evaluate the trained planners on maps of ``grid_size``
    planning with ``k`` steps. ``cfg`` is the run's config with the data node at that size (the
    keys that follow the size through a resolver, such as ``data.max_obstacles``, follow it);
    ``own`` is True for the run's own size and K, whose rows the run's evaluation already has."""

    grid_size: int
    k: int
    cfg: DictConfig
    own: bool


def _entry_int(entry: dict, where: str, name: str, lo: int, hi: int | None = None,
               default: Any = None) -> int:
    value = entry.get(name, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < lo or (
            hi is not None and value > hi):
        bounds = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ConfigError(f"{where}: {name}={value!r} must be an integer {bounds}")
    return value


def plan_sizes(cfg: DictConfig) -> list[PlanSize]:
    """``eval.plan_sizes``: a list of ``{grid_size: 8..64, k: >= 1, max_maps: >= 1}`` (k defaults
    to the size's K, ``k_for_grid``; ``max_maps`` caps ``data.n_test`` and ``data.n_detour`` at
    that size), checked; a bad entry is a one-line ConfigError naming it."""
    entries = OmegaConf.select(cfg, "eval.plan_sizes")
    if entries is None:
        return []
    if not isinstance(entries, ListConfig | list):
        raise ConfigError(f"eval.plan_sizes={entries!r}: must be a list of "
                          "{grid_size: N, k: K} entries (e.g. [{grid_size: 28, k: 36}])")
    own_size, own_k = check_int(cfg, "data.grid_size", 8, 64), check_int(cfg, "model.k", 1, 1000)
    out: list[PlanSize] = []
    for i, entry in enumerate(entries):
        plain = OmegaConf.to_container(entry) if isinstance(entry, DictConfig) else entry
        where = f"eval.plan_sizes[{i}]={plain!r}"
        if not isinstance(plain, dict) or "grid_size" not in plain or set(plain) - set(PLAN_KEYS):
            raise ConfigError(f"{where}: must be a mapping with grid_size and optionally k, "
                              "max_maps (nothing else)")
        size = _entry_int(plain, where, "grid_size", 8, 64)
        k = _entry_int(plain, where, "k", 1, 1000, k_for_grid(size))
        if any((p.grid_size, p.k) == (size, k) for p in out):
            raise ConfigError(f"{where}: {size}x{size} with K={k} is listed twice")
        own = (size, k) == (own_size, own_k)
        if own and "max_maps" in plain:
            raise ConfigError(f"{where}: is the run's own grid size and K, evaluated on "
                              "data.n_test / data.n_detour maps; leave out max_maps")
        sub = copy.deepcopy(cfg)
        with open_dict(sub):
            sub.data.grid_size = size
            if size != own_size:
                # the planners never trained at this size, so no training maps need keeping apart
                # from its test maps (the splits are built in order, each excluding the maps of
                # train and val): one map each keeps that cheap
                sub.data.n_train = sub.data.n_val = 1
            if "max_maps" in plain:
                cap = _entry_int(plain, where, "max_maps", 1)
                sub.data.n_test = min(cap, check_int(cfg, "data.n_test", 1))
                sub.data.n_detour = min(cap, check_int(cfg, "data.n_detour", 1))
        try:
            data_params(sub)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from None
        out.append(PlanSize(size, k, sub, own))
    return out
