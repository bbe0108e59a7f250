"""Planning on a map of one's own (hjvin/route.py, ``python -m hjvin.route``, ``from hjvin import
plan``): map files in each format and their refusals, and a shipped planner's rollout on the
hand-drawn detour of docs/maps/detour.txt, checked move by move against the map."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hjvin
from hjvin.config import ConfigError
from hjvin.route import main, read_map

ROOT = Path(__file__).resolve().parents[1]
DETOUR = ROOT / "docs" / "maps" / "detour.txt"


def test_an_ascii_map_with_its_start_and_goal(tmp_path):
    path = tmp_path / "m.txt"
    path.write_text("#....\n.S.#.\n...#G\n")
    grid = read_map(path)
    assert grid.obstacles.tolist() == [[True, False, False, False, False],
                                       [False, False, False, True, False],
                                       [False, False, False, True, False]]
    assert grid.start == (1, 1) and grid.goal == (2, 4)


@pytest.mark.parametrize("text, said", [
    ("#.x\n...\n", "line 1 has 'x'"),
    ("#..\n..\n", r"rows of \[2, 3\] characters"),
    ("S..\n.S.\n", "two 'S' marks"),
])
def test_a_bad_ascii_map_is_refused_in_one_line(tmp_path, text, said):
    path = tmp_path / "m.txt"
    path.write_text(text)
    with pytest.raises(ConfigError, match=said):
        read_map(path)


def test_csv_npy_and_png_maps_and_which_value_is_an_obstacle(tmp_path):
    import matplotlib.pyplot as plt

    walls = np.array([[0, 1, 0], [0, 1, 0], [0, 0, 0]])
    (tmp_path / "m.csv").write_text("\n".join(",".join(map(str, r)) for r in walls))
    assert (read_map(tmp_path / "m.csv").obstacles == (walls == 1)).all()
    assert (read_map(tmp_path / "m.csv", obstacle_value=0).obstacles == (walls == 0)).all()
    np.save(tmp_path / "m.npy", walls == 1)
    assert (read_map(tmp_path / "m.npy").obstacles == (walls == 1)).all()
    plt.imsave(tmp_path / "m.png", 1.0 - walls, cmap="gray", vmin=0, vmax=1)  # walls black
    assert (read_map(tmp_path / "m.png").obstacles == (walls == 1)).all()
    (tmp_path / "bad.csv").write_text("0,2\n1,0\n")
    with pytest.raises(ConfigError, match=r"holds the values \[0.0, 1.0, 2.0\]"):
        read_map(tmp_path / "bad.csv")
    plt.imsave(tmp_path / "grey.png", np.full((4, 4), 0.5), cmap="gray", vmin=0, vmax=1)
    with pytest.raises(ConfigError, match="grey"):
        read_map(tmp_path / "grey.png")


def legal(path: list[tuple[int, int]], obstacles: np.ndarray) -> bool:
    """Every step of ``path`` one of the 8 moves, onto a free cell of the map."""
    steps = np.diff(np.array(path), axis=0)
    return bool((np.abs(steps) <= 1).all() and (np.abs(steps).sum(1) > 0).all()
                and not any(obstacles[r, c] for r, c in path))


def test_the_shipped_planners_on_the_hand_drawn_detour():
    """VIN walks into the wall between start and goal; HJ-VIN goes round, as the expert does."""
    grid = read_map(DETOUR)
    planners = {p.name: p for p in hjvin.load_planners("thesis-16x16-seed0")}
    vin = hjvin.plan(planners["vin"], grid.obstacles, grid.start, grid.goal)
    hj = hjvin.plan(planners["hjvin"], grid.obstacles, grid.start, grid.goal)
    assert vin.outcome == "violation" and grid.obstacles[vin.attempted]
    assert hj.outcome == "success" and hj.path[0] == grid.start and hj.path[-1] == grid.goal
    assert legal(hj.path, grid.obstacles) and legal(hj.expert_path, grid.obstacles)
    assert hj.steps == len(hj.path) - 1 == len(hj.expert_path) - 1  # the expert's length here
    assert hj.k == 20 and hj.margin.shape == grid.obstacles.shape
    assert (hj.margin[grid.obstacles] < 0).all() and (hj.margin[~grid.obstacles] > 0).all()
    filtered = hjvin.plan(planners["hjvin"], grid.obstacles, grid.start, grid.goal, filter="margin")
    assert filtered.outcome == "success" and filtered.interventions == 0
    with pytest.raises(ConfigError, match="has no safety value"):
        hjvin.plan(planners["vin"], grid.obstacles, grid.start, grid.goal, filter="margin")


def test_the_command_line_prints_each_planners_path_and_draws_them(tmp_path, capsys):
    out = tmp_path / "detour.pdf"
    assert main([str(DETOUR), "--planner", "thesis-16x16-seed0", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "VIN                          violation    0 moves (K = 20)" in said
    assert "  path: 9,1 -> 8,1 (an obstacle)\n" in said  # row 8 of the map is a wall: its first move
    assert DETOUR.read_text().splitlines()[8][1] == "#"
    assert "HJ-VIN                       success     22 moves (K = 20)" in said
    assert out.stat().st_size > 0
    assert main([str(DETOUR), "--planner", "nowhere"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --planner='nowhere': no such run folder") and "\n" not in err
    assert main([str(DETOUR), "--planner", "thesis-16x16-seed0", "--start", "0,0"]) == 2
    assert "--start=0,0: an obstacle cell" in capsys.readouterr().err


def test_planning_from_a_shipped_run_does_not_import_lightning():
    # Lightning costs seconds to import and planning needs the networks alone (issue: under 10 s)
    code = ("import sys; from hjvin import load_planners, plan, read_map; "
            "grid = read_map('docs/maps/detour.txt'); "
            "[plan(p, grid.obstacles, grid.start, grid.goal) for p in load_planners('thesis-16x16-seed0')]; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('lightning', 'pytorch_lightning')))")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]"
