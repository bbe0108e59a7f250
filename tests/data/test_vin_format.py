"""The public VIN's dataset format: export/import round trips, a hand-written file, and files
that are not VIN-format."""

from __future__ import annotations

import io

import numpy as np
import pytest

from hjvin.config import ConfigError
from hjvin.data.splits import DataParams, generate_split
from hjvin.data.vin_format import export_vin, import_vin
from hjvin.worlds.experts import bits_to_mask
from hjvin.worlds.gridworld import World

SAME = ("obstacles", "goals", "pair_map", "pair_pos", "pair_action", "pair_opt",
        "traj_map", "traj_start", "traj_steps", "traj_cost", "pair_traj")


def small_splits(corner_cutting=True):
    params = DataParams(grid_size=8, n_train=12, n_val=1, n_test=6, n_detour=3,
                        paths_per_domain=3, max_obstacles=10, detour_min_extra_steps=4,
                        corner_cutting=corner_cutting)
    train = generate_split(params, "train")
    exclude = set(train.map_hashes())
    return train, generate_split(params, "test", exclude), generate_split(params, "detour", exclude)


def assert_same_data(got, want):
    for name in SAME:
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_export_then_import_gives_the_same_data(tmp_path, corner_cutting):
    train, test, detour = small_splits(corner_cutting)
    for other in (test, detour):
        path = tmp_path / "vin.npz"
        export_vin(path, train, other)
        assert [p.name for p in tmp_path.iterdir()] == ["vin.npz"]  # no temporary left behind
        with np.load(path) as f:
            assert sorted(f.files) == [f"arr_{i}" for i in range(8)]
            x, s1, s2, labels = (f[f"arr_{i}"] for i in range(4, 8))
        m = len(other.pair_map)
        assert x.shape == (m, 2, 8, 8) and s1.shape == s2.shape == labels.shape == (m, 1)
        j = m // 2  # one sample, checked cell by cell
        k = other.pair_map[j]
        np.testing.assert_array_equal(x[j, 0], other.obstacles[k].astype(np.float32))
        assert x[j, 1].sum() == 10 and x[j, 1][tuple(other.goals[k])] == 10
        assert (s1[j, 0], s2[j, 0], labels[j, 0]) == (*other.pair_pos[j], other.pair_action[j])
        assert_same_data(import_vin(path, World(corner_cutting), "train"), train)
        assert_same_data(import_vin(path, World(corner_cutting), "test"), other)


# ---------------------------------------------------------------- a file written by hand


def hand_map():
    """8x8, wall ring, a 2x2 block at rows/cols 3-4, goal (1, 6); two straight expert paths:
    (1, 2) E E E E and (6, 6) N N N N N, each the only shortest way."""
    obstacles = np.zeros((8, 8))
    obstacles[[0, -1], :] = obstacles[:, [0, -1]] = 1
    obstacles[3:5, 3:5] = 1
    goal = np.zeros((8, 8))
    goal[1, 6] = 10
    rows = [(1, 2, 2), (1, 3, 2), (1, 4, 2), (1, 5, 2)] + [(r, 6, 0) for r in (6, 5, 4, 3, 2)]
    return np.stack([obstacles, goal]), rows


def write_vin(path, image_of_row, rows):
    """A VIN-format file as the public script writes it: float64 images repeated per sample,
    M x 1 columns; the same data in the train and the test part."""
    x = np.stack([image_of_row[i] for i in range(len(rows))])
    cols = [np.array([[r[k]] for r in rows]) for k in range(3)]
    np.savez_compressed(path, x, *cols, x, *cols)


def test_hand_written_file_in_path_order(tmp_path):
    image, rows = hand_map()
    write_vin(tmp_path / "hand.npz", [image] * len(rows), rows)
    data = import_vin(tmp_path / "hand.npz", World(), "test")
    assert data.n_maps == 1
    np.testing.assert_array_equal(data.obstacles[0], image[0] == 1)
    assert data.goals.tolist() == [[1, 6]]
    assert data.pair_map.tolist() == [0] * 9
    assert data.pair_pos.tolist() == [[r, c] for r, c, _ in rows]
    assert data.pair_action.tolist() == [a for _, _, a in rows]
    np.testing.assert_array_equal(data.optimal_mask, np.eye(8, dtype=bool)[data.pair_action])
    assert data.traj_start.tolist() == [[1, 2], [6, 6]]
    assert data.traj_steps.tolist() == [4, 5]
    assert data.traj_cost.tolist() == [4.0, 5.0]
    assert data.pair_traj.tolist() == [0] * 4 + [1] * 5


def test_hand_written_file_out_of_order(tmp_path):
    image, rows = hand_map()
    rows = rows[::-1]  # rows no longer run path by path: starts come from the labels alone
    write_vin(tmp_path / "hand.npz", [image] * len(rows), rows)
    data = import_vin(tmp_path / "hand.npz", World(), "train")
    assert data.traj_map.tolist() == [0, 0]
    assert data.traj_start.tolist() == [[6, 6], [1, 2]]  # in order of first appearance
    assert data.traj_steps.tolist() == [5, 4]  # our expert's path lengths
    assert data.pair_traj.tolist() == [-1] * 9
    assert data.pair_pos.tolist() == [[r, c] for r, c, _ in rows]


def test_repeated_images_become_maps_in_first_appearance_order(tmp_path):
    image_a, rows = hand_map()
    image_b = image_a.copy()
    image_b[1] = 0
    image_b[1, 6, 6] = 10  # same obstacles, another goal: another map
    b_rows = [(6, 2, 2), (6, 3, 2), (6, 4, 2), (6, 5, 2)]  # E to (6, 6)
    all_rows = rows[:4] + b_rows + rows[4:]
    images = [image_a] * 4 + [image_b] * 4 + [image_a] * 5
    write_vin(tmp_path / "two.npz", images, all_rows)
    data = import_vin(tmp_path / "two.npz", World())
    assert data.n_maps == 2
    assert data.goals.tolist() == [[1, 6], [6, 6]]
    assert data.pair_map.tolist() == [0] * 4 + [1] * 4 + [0] * 5
    assert data.traj_map.tolist() == [0, 1, 0]
    assert data.traj_steps.tolist() == [4, 4, 5]
    assert bits_to_mask(data.pair_opt)[np.arange(13), data.pair_action].all()


# ---------------------------------------------------------------- not VIN-format


def good_arrays():
    image, rows = hand_map()
    x = np.stack([image] * len(rows))
    return [x, *(np.array([[r[k]] for r in rows]) for k in range(3))]


def with_part(fn):
    def build(path):
        arrays = fn(good_arrays())
        np.savez(path, *arrays, *arrays)
    return build


def set_item(arrays, i, value):
    arrays[i] = value
    return arrays


def obstacle_half(a):
    a[0][3, 0, 1, 1] = 0.5
    return a


def two_goals(a):
    a[0][2, 1, 2, 2] = 10
    return a


def no_goal(a):
    a[0][5, 1] = 0
    return a


def state_on_obstacle(a):
    a[1][0, 0] = 3
    a[2][0, 0] = 3
    return a


def goal_on_obstacle(a):
    a[0][:, 0, 1, 6] = 1
    return a


def npy_bytes(a):
    buffer = io.BytesIO()
    np.save(buffer, a)
    return buffer.getvalue()


BAD = {
    "text": (lambda p: p.write_text("not numpy"), "not a VIN-format file"),
    "npy": (lambda p: p.write_bytes(npy_bytes(np.zeros(3))), "not an .npz archive"),
    "train only": (lambda p: np.savez(p, *good_arrays()), "missing arr_4"),
    "X ndim 3": (with_part(lambda a: set_item(a, 0, a[0][:, 0])), "M x 2 x H x W"),
    "3 channels": (with_part(lambda a: set_item(a, 0, np.concatenate([a[0], a[0][:, :1]], 1))),
                   "3 channels"),
    "short S1": (with_part(lambda a: set_item(a, 1, a[1][:-1])), "S1 has 8 rows"),
    "labels 2-d": (with_part(lambda a: set_item(a, 3, np.zeros((9, 2), int))), "labels has shape"),
    "float S2": (with_part(lambda a: set_item(a, 2, a[2] + 0.5)), "S2 holds non-integer"),
    "non-binary": (with_part(obstacle_half), "not binary"),
    "two goals": (with_part(two_goals), "image 2 has 2 goal cells"),
    "no goal": (with_part(no_goal), "image 5 has 0 goal cells"),
    "label 8": (with_part(lambda a: set_item(a, 3, a[3] + 8)), "labels has values outside"),
    "row 8": (with_part(lambda a: set_item(a, 1, a[1] + 7)), "S1 has values outside"),
    "state on obstacle": (with_part(state_on_obstacle), "on an obstacle"),
    "goal on obstacle": (with_part(goal_on_obstacle), "on an obstacle"),
    "empty": (with_part(lambda a: [x[:0] for x in a]), "no samples"),
}


@pytest.mark.parametrize("case", BAD)
def test_not_vin_format_is_a_config_error(tmp_path, case):
    build, problem = BAD[case]
    path = tmp_path / "bad.npz"
    build(path)
    with pytest.raises(ConfigError) as err:
        import_vin(path, World(), "test")
    message = str(err.value)
    assert str(path) in message and problem in message and "\n" not in message


def test_missing_file_and_bad_part(tmp_path):
    with pytest.raises(FileNotFoundError):
        import_vin(tmp_path / "absent.npz", World())
    image, rows = hand_map()
    write_vin(tmp_path / "hand.npz", [image] * len(rows), rows)
    with pytest.raises(ConfigError, match="part='val'"):
        import_vin(tmp_path / "hand.npz", World(), "val")


# ---------------------------------------------------------------- export at scale


def test_streamed_export_writes_what_savez_would_in_bounded_memory(tmp_path, monkeypatch):
    """Chunks of one sample each: the arrays equal an independent per-sample construction
    (np.savez_compressed of images built sample by sample), and the peak memory of the export
    stays far below one whole X."""
    import dataclasses
    import tracemalloc

    from hjvin.data import vin_format

    train, test, _ = small_splits()
    monkeypatch.setattr(vin_format, "CHUNK_BYTES", 1)
    m = len(test.pair_map)
    want_x = np.zeros((m, 2, 8, 8), np.float32)
    for j, k in enumerate(test.pair_map):
        want_x[j, 0] = test.obstacles[k]
        want_x[j, 1][tuple(test.goals[k])] = 10
    ref = tmp_path / "ref.npz"
    np.savez_compressed(ref, arr_4=want_x)
    export_vin(tmp_path / "x.npz", None, test)
    with np.load(tmp_path / "x.npz") as f, np.load(ref) as r:
        assert sorted(f.files) == [f"arr_{i}" for i in range(4, 8)]
        np.testing.assert_array_equal(f["arr_4"], r["arr_4"])
        np.testing.assert_array_equal(f["arr_7"][:, 0], test.pair_action)
    assert_same_data(import_vin(tmp_path / "x.npz", World(), "test"), test)
    # memory: 400 copies of the split's pairs (20 000 samples, 10 MB of X) in 64 KiB chunks
    monkeypatch.setattr(vin_format, "CHUNK_BYTES", 64 << 10)
    big = dataclasses.replace(test, pair_map=np.tile(test.pair_map, 400),
                              pair_pos=np.tile(test.pair_pos, (400, 1)),
                              pair_action=np.tile(test.pair_action, 400))
    tracemalloc.start()
    export_vin(tmp_path / "big.npz", None, big)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    x_bytes = len(big.pair_map) * 2 * 8 * 8 * 4
    assert peak < x_bytes / 5, (peak, x_bytes)  # S1, S2, labels (480 KB) are written whole


def test_an_import_that_cannot_fit_is_one_line(tmp_path, monkeypatch):
    from hjvin.data import vin_format

    train, test, _ = small_splits()
    export_vin(tmp_path / "x.npz", train, test)
    monkeypatch.setattr(vin_format, "free_memory", lambda: 1000)
    with pytest.raises(ConfigError, match=r"arr_4 \(\d+ x 2 x 8 x 8 float32\) needs .* GiB"):
        import_vin(tmp_path / "x.npz", World(), "test")
