"""STRNet's channel multiplier (``STRNet(width=W)``, ``meta["width"]``): width 1 is the shipped
network exactly, a wider net has the parameters its widths imply, and the option survives a
weight file and a training run (files without the key build width 1)."""

from __future__ import annotations

import pytest
import torch

from damagemap.segment.model import STRNet, count_parameters
from damagemap.segment.weights import DEFAULT_WEIGHTS, load_model, save_weights

torch.set_num_threads(1)


def test_width_one_is_the_plain_network():
    torch.manual_seed(0)
    a = STRNet().eval()
    torch.manual_seed(0)
    b = STRNet(width=1.0).eval()
    assert [(k, v.shape) for k, v in a.state_dict().items()] == [(k, v.shape) for k, v in b.state_dict().items()]
    x = torch.rand(1, 3, 32, 48)
    with torch.no_grad():
        assert torch.equal(a(x), b(x))


def test_wider_net_scales_every_channel_count():
    plain, wide = STRNet(), STRNet(width=2.0)
    assert wide.trunk == 48 and wide.stem[0][0].out_channels == 48
    assert wide.encoder[4].body[0][0].out_channels == 2 * plain.encoder[4].body[0][0].out_channels  # 360 -> 720
    assert wide.coarse[2][0].out_channels == 144 and wide.head[0].in_channels == 48 + 36
    # pointwise convs dominate: parameters grow by about width squared
    assert 3.5 < count_parameters(wide) / count_parameters(plain) < 4.2
    for w in (0.5, 1.5, 3.0):  # odd multipliers still give a network of the contract's shape
        x = torch.rand(2, 3, 32, 64)
        with torch.no_grad():
            assert STRNet(width=w).eval()(x).shape == (2, 1, 32, 64)


@pytest.mark.parametrize("w", [0.0, -1.0, 0.2, 9.0])
def test_width_out_of_range_is_refused(w):
    with pytest.raises(ValueError, match="width"):
        STRNet(width=w)


def test_width_is_recorded_in_meta_and_rebuilt_on_load(tmp_path):
    from damagemap.errors import InputError

    torch.manual_seed(2)
    m = STRNet(width=1.5).eval()
    save_weights(m, tmp_path / "w.pt", meta={"width": 1.5, "se_context": 160})
    loaded = load_model(tmp_path / "w.pt")
    assert loaded.width == 1.5
    ref = STRNet(width=1.5).eval()
    ref.load_state_dict({k: v.half().float() if v.is_floating_point() else v for k, v in m.state_dict().items()})
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        assert torch.equal(loaded(x), ref(x))
    save_weights(m, tmp_path / "no_meta.pt", meta={})  # without the key: width 1, which it does not fit
    with pytest.raises(InputError, match="do not fit"):
        load_model(tmp_path / "no_meta.pt")


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no shipped weights")
def test_shipped_weights_build_width_one():
    assert load_model().width == 1.0


def test_train_config_width_writes_meta(tmp_path):
    from test_segment_fullres import train_tiny

    from damagemap.segment.train import TrainConfig, train_strnet

    out, blob = train_tiny(tmp_path, seed=5, width=0.5)
    assert blob["meta"]["width"] == 0.5 and blob["state_dict"]["stem.0.0.weight"].shape[0] == 12
    assert load_model(out).width == 0.5
    train_strnet(tmp_path / "d", tmp_path / "plain.pt", log=None, config=TrainConfig(
        epochs=1, steps_per_epoch=1, batch=2, crop=32, threads=1))
    assert "width" not in torch.load(tmp_path / "plain.pt", weights_only=True)["meta"]
