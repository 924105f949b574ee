"""STRNet's optional full-resolution refiner (``STRNet(fullres=C)``, ``meta["fullres"]``): a warm
start from plain weights computes the same logits, the option survives a weight file, plain files
still build the plain network, and the refiner learns (it can sharpen a blurred logit)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from damagemap.segment.model import STRNet, count_parameters
from damagemap.segment.weights import DEFAULT_WEIGHTS, load_model, save_weights

torch.set_num_threads(1)


def test_refiner_adds_few_parameters_and_starts_as_identity(tmp_path):
    plain = STRNet().eval()
    save_weights(plain, tmp_path / "plain.pt")
    from damagemap.segment.train import init_matching

    refined = STRNet(fullres=8)
    assert init_matching(refined, tmp_path / "plain.pt") == len(plain.state_dict())
    refined.eval()
    # 4*8*9 + 8 (first conv) + 8*9 + 1 (second conv) = 369 more parameters
    assert count_parameters(refined) - count_parameters(plain) == 369
    x = torch.rand(2, 3, 48, 64)
    with torch.no_grad():
        a = load_model(tmp_path / "plain.pt")(x)
        b = refined(x)
    assert torch.equal(a, b)  # the last conv starts at zero: the refiner adds exactly 0


def test_fullres_is_recorded_in_meta_and_rebuilt_on_load(tmp_path):
    torch.manual_seed(1)
    m = STRNet(fullres=4).eval()
    with torch.no_grad():
        m.refine[2].weight.normal_(0, 0.1)  # a trained (non-zero) refiner
    save_weights(m, tmp_path / "r.pt", meta={"fullres": 4})
    loaded = load_model(tmp_path / "r.pt")
    assert loaded.fullres == 4 and hasattr(loaded, "refine")
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        ref = STRNet(fullres=4).eval()
        ref.load_state_dict({k: v.half().float() if v.is_floating_point() else v for k, v in m.state_dict().items()})
        assert torch.equal(loaded(x), ref(x))
        assert not torch.equal(loaded(x), STRNet().eval()(x))
    # the refiner's tensors without the meta entry do not fit the plain network: a clear error
    save_weights(m, tmp_path / "no_meta.pt", meta={})
    from damagemap.errors import InputError

    with pytest.raises(InputError, match="do not fit"):
        load_model(tmp_path / "no_meta.pt")


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no shipped weights")
def test_shipped_weights_still_build_the_plain_network():
    m = load_model()
    assert m.fullres == 0 and not hasattr(m, "refine")


def test_refiner_learns_to_sharpen_a_blurred_logit():
    """Only the refiner trains, on a frozen, blurred head: the loss must fall by a clear margin."""
    from damagemap.segment.losses import segmentation_loss

    torch.manual_seed(0)
    m = STRNet(fullres=8).train()
    for name, p in m.named_parameters():
        p.requires_grad_(name.startswith("refine"))
    rng = np.random.default_rng(0)
    x = rng.uniform(0.5, 0.7, (4, 3, 32, 32)).astype(np.float32)
    y = np.zeros((4, 1, 32, 32), np.float32)
    for i in range(4):
        c = int(rng.integers(8, 24))
        x[i, :, :, c:c + 2] = 0.15  # a dark 2-px line, labelled
        y[i, 0, :, c:c + 2] = 1
    x, y = torch.from_numpy(x), torch.from_numpy(y)
    opt = torch.optim.Adam([p for p in m.parameters() if p.requires_grad], lr=2e-2)
    losses = []
    for _ in range(40):
        loss = segmentation_loss(m(x), y, alpha=0.5)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.6 * losses[0], (losses[0], losses[-1])


def train_tiny(tmp_path, *, seed: int, **config):
    """Two steps of ``train_strnet`` on a line dataset with these ``TrainConfig`` options: the
    weight file's path and its loaded blob."""
    from damagemap.segment.train import TrainConfig, train_strnet

    _line_dataset(tmp_path / "d", seed=seed, columns=True)
    out = tmp_path / "w.pt"
    train_strnet(tmp_path / "d", out, log=None, config=TrainConfig(
        epochs=1, steps_per_epoch=2, batch=2, crop=32, threads=1, **config))
    return out, torch.load(out, weights_only=True)


def test_train_config_fullres_writes_meta(tmp_path):
    out, blob = train_tiny(tmp_path, seed=2, fullres=4)
    assert blob["meta"]["fullres"] == 4 and "refine.0.weight" in blob["state_dict"]
    assert load_model(out).fullres == 4


def test_train_only_freezes_everything_else(tmp_path):
    """``TrainConfig(train_only="refine")``: the refiner moves; every other tensor of the warm start,
    BatchNorm running statistics included, is written back unchanged (fp16 round trip)."""
    from damagemap.segment.train import TrainConfig, train_strnet

    _line_dataset(tmp_path / "d", seed=3, columns=False)
    torch.manual_seed(4)
    start = STRNet(fullres=4)
    save_weights(start, tmp_path / "start.pt", meta={"fullres": 4})
    out = tmp_path / "w.pt"
    train_strnet(tmp_path / "d", out, log=None, config=TrainConfig(
        epochs=1, steps_per_epoch=3, batch=2, crop=32, threads=1, fullres=4, train_only="refine",
        init=str(tmp_path / "start.pt"), ema=0.0, lr=1e-2))
    before = torch.load(tmp_path / "start.pt", weights_only=True)["state_dict"]
    after = torch.load(out, weights_only=True)["state_dict"]
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith("refine") for k in changed), sorted(changed)[:5]
    assert "refine.2.weight" in changed  # the zero-initialised last conv learned something
    with pytest.raises(ValueError, match="train_only"):
        train_strnet(tmp_path / "d", tmp_path / "x.pt", log=None, config=TrainConfig(
            epochs=1, steps_per_epoch=1, batch=2, crop=32, threads=1, train_only="nothing"))


def _line_dataset(root, *, seed: int, columns: bool) -> None:
    """Two 64x64 grey images with a dark 2-px line (a column or a row) and its mask."""
    from PIL import Image

    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    rng = np.random.default_rng(seed)
    line = (slice(None), slice(30, 32)) if columns else (slice(20, 22), slice(None))
    for i in range(2):
        img = rng.integers(120, 180, (64, 64, 3), dtype=np.uint8)
        mask = np.zeros((64, 64), np.uint8)
        img[line] = 40
        mask[line] = 255
        Image.fromarray(img).save(root / "images" / f"{i:03d}.png")
        Image.fromarray(mask).save(root / "masks" / f"{i:03d}.png")
