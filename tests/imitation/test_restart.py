"""Stage 1's second start (``optim.restart``): a scratch planner whose best validation accuracy
stays under ``optim.restart_below`` is trained again from a fresh init under another seed, and
the better start is kept; one over the bar trains exactly as without the key, and stage 2
never restarts."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch
from test_train import run_in

import hjvin.imitation.lit
from hjvin.imitation.stages import RESTART_SEED, restart_epochs

FIRST = ["planner=[vin]", "recipe=thesis", "trainer.max_epochs=2"]


@pytest.mark.parametrize("role, score, below, epochs, want", [
    ("scratch", 0.95, 0.99, 45, 45),   # under the bar: a second cycle
    ("scratch", 0.99, 0.99, 45, 0),    # at it: none
    ("scratch", 0.95, 0.99, 0, 0),     # off
    ("scratch", None, 0.99, 45, 0),    # no best checkpoint to judge by
    ("transfer", 0.5, 0.99, 45, 0),    # stage 2 never restarts
])
def test_the_rule(role, score, below, epochs, want):
    optim = {"restart": epochs, "restart_below": below}
    assert restart_epochs(SimpleNamespace(role=role), optim, score) == want


def state_at_fit_start(monkeypatch) -> list[dict]:
    """The planner's parameters as each fit starts (after Lightning restored any checkpoint)."""
    seen = []
    original = hjvin.imitation.lit.PlannerModule.on_fit_start

    def record(self):
        seen.append({k: v.detach().clone() for k, v in self.state_dict().items()})
        return original(self)

    monkeypatch.setattr(hjvin.imitation.lit.PlannerModule, "on_fit_start", record, raising=False)
    return seen


def weights(path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def test_under_the_bar_a_second_start_from_a_fresh_init_and_the_better_is_kept(tmp_path,
                                                                                monkeypatch):
    seen = state_at_fit_start(monkeypatch)
    metrics = run_in(tmp_path / "run", *FIRST, "seed=0", "optim.restart=2", "optim.restart_below=1.0",
                     "optim.restarts=1")
    assert metrics["status"] == "ok"
    assert len(seen) == 2  # the first start, then the second
    # the second start's init is the one a run of seed 0 + RESTART_SEED starts from (its maps,
    # drawn from the run's seed, are another matter)
    other = run_in(tmp_path / "other", *FIRST, f"seed={RESTART_SEED}", "optim.restart=0")
    assert other["status"] == "ok" and len(seen) == 3
    assert all(torch.equal(seen[1][k], seen[2][k]) for k in seen[2])
    assert not all(torch.equal(seen[0][k], seen[1][k]) for k in seen[1])  # not the first's
    vin = tmp_path / "run" / "vin"
    done = json.loads((vin / "done.json").read_text())
    assert done["restart"] == 2
    second = torch.load(vin / "checkpoints" / "restart" / "best.ckpt", map_location="cpu",
                        weights_only=True)
    first = torch.load(vin / "checkpoints" / "best.ckpt", map_location="cpu", weights_only=True)
    score = {name: max(cb["best_model_score"].item() for key, cb in ckpt["callbacks"].items()
                       if "'val/acc'" in key) for name, ckpt in (("first", first), ("second", second))}
    assert done["best_val_acc"] == pytest.approx(max(score.values()))  # the better start's
    chosen = "vin/checkpoints/restart/best.ckpt" if score["second"] > score["first"] else \
        "vin/checkpoints/best.ckpt"
    assert done["best"] == chosen
    assert second["epoch"] == 1  # its own two epochs (0-based), a start of its own
    assert (tmp_path / "run" / "tb" / "vin" / "restart").is_dir()  # logged apart


def test_a_stalled_second_start_gets_a_third_under_its_own_seed(tmp_path, monkeypatch):
    seen = state_at_fit_start(monkeypatch)
    one = ["planner=[vin]", "recipe=thesis", "trainer.max_epochs=1", "optim.restart=1"]
    metrics = run_in(tmp_path / "run", *one, "seed=0", "optim.restarts=2", "optim.restart_below=1.0")
    assert metrics["status"] == "ok" and len(seen) == 3  # never over a bar of 1.0: every start
    vin = tmp_path / "run" / "vin"
    assert (vin / "checkpoints" / "restart2" / "best.ckpt").is_file()
    assert (tmp_path / "run" / "tb" / "vin" / "restart2").is_dir()
    done = json.loads((vin / "done.json").read_text())
    assert done["starts"] == 3 and done["restart"] == 1
    other = run_in(tmp_path / "other", *one, f"seed={2 * RESTART_SEED}", "optim.restart=0")
    assert other["status"] == "ok" and len(seen) == 4
    assert all(torch.equal(seen[2][k], seen[3][k]) for k in seen[3])  # seed + 2000's init
    assert not all(torch.equal(seen[1][k], seen[2][k]) for k in seen[2])
    # a planner's checkpoint in any start's folder belongs to the run
    from hjvin.reporting.run_folder import checkpoint_run
    assert checkpoint_run(vin / "checkpoints" / "restart2" / "best.ckpt") == tmp_path / "run"
    assert checkpoint_run(vin / "checkpoints" / "restartx" / "best.ckpt") is None


def test_over_the_bar_the_planner_trains_as_without_the_key(tmp_path):
    plain = run_in(tmp_path / "plain", *FIRST, "optim.restart=0")
    never = run_in(tmp_path / "never", *FIRST, "optim.restart=2", "optim.restart_below=0.0")
    assert not (tmp_path / "never" / "vin" / "checkpoints" / "restart").exists()
    assert "restart" not in json.loads((tmp_path / "never" / "vin" / "done.json").read_text())
    assert plain["results"] == never["results"]
    a = weights(tmp_path / "plain" / "vin" / "checkpoints" / "best.ckpt")
    b = weights(tmp_path / "never" / "vin" / "checkpoints" / "best.ckpt")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_stage_two_never_restarts_and_a_rerun_keeps_the_result(tmp_path):
    overrides = ["planner=[vin,hjvin]", "recipe=thesis", "trainer.max_epochs=1",
                 "stage2.max_epochs=1", "optim.restart=1", "optim.restart_below=1.0",
                 "optim.restarts=1"]
    first = run_in(tmp_path / "run", *overrides)
    assert (tmp_path / "run" / "vin" / "checkpoints" / "restart").is_dir()
    assert not (tmp_path / "run" / "hjvin" / "checkpoints" / "restart").exists()
    # stopped after both cycles but before its record: the rerun trains nothing again
    (tmp_path / "run" / "vin" / "done.json").unlink()
    (tmp_path / "run" / "hjvin" / "done.json").unlink()
    again = run_in(tmp_path / "run", *overrides)
    assert again["results"] == first["results"]


@pytest.mark.parametrize("key, value", [("optim.restart", "-1"), ("optim.restart_below", "1.5"),
                                        ("optim.restarts", "-2")])
def test_a_bad_value_is_one_line_naming_the_key(tmp_path, capfd, key, value):
    with pytest.raises(SystemExit) as stopped:
        run_in(tmp_path / "run", *FIRST, f"{key}={value}")
    assert stopped.value.code != 0
    err = capfd.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"error: {key}={value}:") and "Traceback" not in "".join(err)
