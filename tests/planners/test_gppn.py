"""The GPPN against computations written here with torch's own layers: ``nn.LSTMCell`` on one
row per cell and ``F.conv2d`` calls, values and gradients, in float64 on random weights."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from hjvin.data.splits import DataParams, generate_split
from hjvin.imitation.batches import MapCollate
from hjvin.planners.gppn import GPPN, fold_taps, lstm_step, lstm_weight, map_conv


def rows(t: torch.Tensor) -> torch.Tensor:
    """``B x C x H x W`` -> one row per cell, ``(B * H * W) x C``."""
    return t.permute(0, 2, 3, 1).reshape(-1, t.shape[1])


def unrows(r: torch.Tensor, b: int, h: int, w: int) -> torch.Tensor:
    """The inverse of :func:`rows`."""
    return r.reshape(b, h, w, -1).permute(0, 3, 1, 2)


def reference_logits(model: GPPN, images: torch.Tensor) -> torch.Tensor:
    """GPPN the slow way: conv2d calls and ``model.lstm`` called as an LSTMCell on the rows
    of all cells, as the authors' code does. ``B x 8 x H x W``."""
    b, _, h, w = images.shape
    hid = F.conv2d(images, model.hid.weight, model.hid.bias, padding=1)
    hr = rows(F.conv2d(hid, model.h0.weight, model.h0.bias, padding=1))
    cr = rows(F.conv2d(hid, model.c0.weight, model.c0.bias, padding=1))
    for _ in range(model.k - 1):
        x = F.conv2d(unrows(hr, b, h, w), model.conv.weight, model.conv.bias,
                     padding=model.kernel // 2)
        hr, cr = model.lstm(rows(x), (hr, cr))
    return F.conv2d(unrows(hr, b, h, w), model.policy.weight)


def random_images(b: int, h: int, w: int, seed: int = 0) -> torch.Tensor:
    """Obstacles (1) on about a third of the cells, one goal (10) per map."""
    gen = torch.Generator().manual_seed(seed)
    images = torch.zeros(b, 2, h, w, dtype=torch.float64)
    images[:, 0] = (torch.rand(b, h, w, generator=gen) < 0.3).double()
    cell = torch.randint(0, h * w, (b,), generator=gen)
    images[torch.arange(b), 1, cell // w, cell % w] = 10.0
    images[torch.arange(b), 0, cell // w, cell % w] = 0.0
    return images


def test_lstm_step_equals_lstm_cell_at_every_cell():
    torch.manual_seed(0)
    b, l_h, h, w = 3, 5, 4, 6
    model = GPPN(k=2, l_h=l_h, kernel=3).double()
    cell = torch.nn.LSTMCell(1, l_h).double()
    cell.load_state_dict(model.lstm.state_dict())
    x = torch.randn(b, 1, h * w, dtype=torch.float64, requires_grad=True)
    h0 = torch.randn(b, l_h, h * w, dtype=torch.float64, requires_grad=True)
    c0 = torch.randn(b, l_h, h * w, dtype=torch.float64, requires_grad=True)
    hn, cn = lstm_step(x, h0, c0, lstm_weight(model.lstm))

    flat = lambda t: t.transpose(1, 2).reshape(-1, t.shape[1])  # noqa: E731
    xr, hr, cr = (flat(t.detach()).requires_grad_() for t in (x, h0, c0))
    hn_ref, cn_ref = cell(xr, (hr, cr))
    back = lambda r, c: r.reshape(b, h * w, c).transpose(1, 2)  # noqa: E731
    torch.testing.assert_close(hn, back(hn_ref, l_h), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(cn, back(cn_ref, l_h), rtol=1e-12, atol=1e-12)

    gh = torch.randn_like(hn)
    gc = torch.randn_like(cn)
    ((hn * gh).sum() + (cn * gc).sum()).backward()
    ((hn_ref * flat(gh)).sum() + (cn_ref * flat(gc)).sum()).backward()
    for name, p in model.lstm.named_parameters():
        torch.testing.assert_close(p.grad, dict(cell.named_parameters())[name].grad)
    for t, r in ((x, xr), (h0, hr), (c0, cr)):
        torch.testing.assert_close(t.grad, back(r.grad, t.shape[1]))


@pytest.mark.parametrize("f", [1, 3, 5, 9])
def test_map_conv_equals_conv2d(f):
    # 9 > both sides of the 4 x 7 maps: taps off the grid everywhere
    torch.manual_seed(f)
    b, l_h, h, w = 2, 3, 4, 7
    weight = torch.randn(1, l_h, f, f, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(1, dtype=torch.float64, requires_grad=True)
    maps = torch.randn(b, l_h, h, w, dtype=torch.float64, requires_grad=True)
    out = map_conv(maps.flatten(2), fold_taps(weight), bias, (h, w))
    ref = F.conv2d(maps, weight, bias, padding=f // 2)
    torch.testing.assert_close(out, ref.flatten(2))
    grad = torch.randn_like(ref)
    got = torch.autograd.grad((out * grad.flatten(2)).sum(), (maps, weight, bias))
    want = torch.autograd.grad((ref * grad).sum(), (maps, weight, bias))
    for g, r in zip(got, want, strict=True):
        torch.testing.assert_close(g, r)


@pytest.mark.parametrize("k, kernel", [(1, 3), (2, 1), (4, 3), (5, 5)])
def test_gppn_equals_reference_values_and_gradients(k, kernel):
    torch.manual_seed(k * 10 + kernel)
    model = GPPN(k=k, l_h=6, kernel=kernel).double()
    ref = copy.deepcopy(model)
    images = random_images(2, 5, 7)
    logits = model.plan(images)["logits"]
    want = reference_logits(ref, images)
    torch.testing.assert_close(logits, want, rtol=1e-10, atol=1e-10)

    weight = torch.randn_like(logits)
    (logits * weight).sum().backward()
    (want * weight).sum().backward()
    for (name, p), (_, q) in zip(model.named_parameters(), ref.named_parameters(), strict=True):
        if q.grad is None:  # k = 1: the recurrence's weights take no part
            assert p.grad is None or not p.grad.any(), name
        else:
            torch.testing.assert_close(p.grad, q.grad, rtol=1e-9, atol=1e-10, msg=name)


def test_forward_is_policy_logits_gathered_and_shapes():
    torch.manual_seed(1)
    b, h, w, l_h = 3, 6, 5, 7
    model = GPPN(k=3, l_h=l_h, kernel=3)
    images = random_images(b, h, w).float()
    planned = model.plan(images)
    assert planned["logits"].shape == (b, 8, h, w)
    assert planned["hidden"].shape == (b, l_h, h, w)
    torch.testing.assert_close(model.policy_logits(images), planned["logits"])

    map_index = torch.tensor([0, 2, 2, 1, 0, 2])
    rs = torch.tensor([0, 5, 3, 2, 5, 0])
    cs = torch.tensor([0, 4, 1, 2, 4, 0])
    got = model(images, map_index, rs, cs)
    assert got.shape == (len(map_index), 8)
    torch.testing.assert_close(got, planned["logits"][map_index, :, rs, cs])


def test_gradients_reach_every_parameter():
    torch.manual_seed(2)
    model = GPPN(k=3, l_h=4, kernel=3)
    images = random_images(2, 5, 5).float()
    map_index, rs, cs = torch.tensor([0, 1, 1]), torch.tensor([0, 2, 4]), torch.tensor([1, 2, 3])
    F.cross_entropy(model(images, map_index, rs, cs), torch.tensor([0, 5, 7])).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"k": 0}, r"model\.k=0: must be an integer >= 1"),
        ({"k": -3}, r"model\.k=-3: must be"),
        ({"k": 2.5}, r"model\.k=2\.5: must be an integer"),
        ({"k": True}, r"model\.k=True: must be"),
        ({"k": 5, "l_h": 0}, r"model\.l_h=0: must be an integer >= 1"),
        ({"k": 5, "kernel": 4}, r"model\.kernel=4: must be an odd integer >= 1"),
        ({"k": 5, "kernel": 0}, r"model\.kernel=0: must be an odd integer >= 1"),
        ({"k": 5, "kernel": -1}, r"model\.kernel=-1: must be"),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GPPN(**kwargs)


def test_a_few_adam_steps_lower_the_cross_entropy_on_generated_maps():
    torch.manual_seed(0)
    data = generate_split(
        DataParams(grid_size=8, n_train=16, max_obstacles=8, paths_per_domain=2), "train"
    )
    batch = MapCollate(data)(list(range(data.n_maps)))
    model = GPPN(k=10, l_h=16, kernel=5)
    opt = torch.optim.Adam(model.parameters(), lr=0.01)

    def loss() -> torch.Tensor:
        logits = model(batch.images, batch.map_index, batch.rows, batch.cols)
        return F.cross_entropy(logits, batch.actions)

    with torch.no_grad():
        before = loss().item()
    for _ in range(15):
        opt.zero_grad()
        value = loss()
        value.backward()
        opt.step()
    with torch.no_grad():
        after = loss().item()
    assert after < 0.8 * before, (before, after)
