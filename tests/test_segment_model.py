"""STRNet architecture, focal-Tversky loss, a few real training steps, weight files."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.errors import InputError
from damagemap.segment.losses import focal_tversky_loss, tversky_index
from damagemap.segment.model import SE_CONTEXT, STRIDE, HSigmoid, HSwish, STRModule, STRNet, Swish, count_parameters
from damagemap.segment.weights import load_model, save_weights

torch.set_num_threads(1)


def test_parameter_count_is_about_two_million():
    n = count_parameters(STRNet())
    assert 1_900_000 <= n <= 2_500_000, n


def test_output_shape_and_stride_check():
    m = STRNet().eval()
    with torch.no_grad():
        y = m(torch.rand(2, 3, 48, 64))
    assert y.shape == (2, 1, 48, 64)
    with pytest.raises(ValueError, match="multiples of 16"):
        m(torch.rand(1, 3, 40, 64))
    assert STRIDE == 16


def test_swish_beta_is_a_trained_parameter():
    s = Swish()
    assert [n for n, _ in s.named_parameters()] == ["beta"]
    x = torch.linspace(-3, 3, 7)
    s(x).sum().backward()
    assert s.beta.grad is not None and abs(float(s.beta.grad)) > 0
    assert torch.allclose(Swish(1.0)(x), x * torch.sigmoid(x))
    swish_params = [p for n, p in STRNet().named_parameters() if n.endswith(".beta")]
    assert len(swish_params) == 4  # modules 10-11 at 1/16: expand and depthwise activations


def test_hard_activations_by_hand():
    x = torch.tensor([-4.0, -3.0, 0.0, 3.0, 4.0])
    assert torch.allclose(HSigmoid()(x), torch.tensor([0.0, 0.0, 0.5, 1.0, 1.0]))
    assert torch.allclose(HSwish()(x), torch.tensor([0.0, 0.0, 0.0, 3.0, 4.0]))


@pytest.mark.parametrize("config,stride,out_hw", [(1, 1, 16), (2, 1, 16), (2, 2, 8), (3, 1, 16)])
def test_str_module_configurations(config, stride, out_hw):
    m = STRModule(config, 24, 48, 24, 3, stride, "swish").eval()
    has_se = any(type(x).__name__ == "SqueezeExcite" for x in m.modules())
    assert has_se == (config in (2, 3))
    assert m(torch.rand(1, 24, 16, 16)).shape == (1, 24, out_hw, out_hw)


def test_focal_tversky_by_hand():
    target = torch.tensor([[[[1.0, 1.0, 0.0, 0.0]]]])
    perfect = torch.tensor([[[[20.0, 20.0, -20.0, -20.0]]]])
    assert float(focal_tversky_loss(perfect, target)) < 1e-4
    # prob 0.5 everywhere: TP = 1, FN = 1, FP = 1 -> TI = (1 + 1) / (1 + 0.7 + 0.3 + 1) = 2/3
    half = torch.zeros_like(target)
    assert float(tversky_index(torch.sigmoid(half), target)) == pytest.approx(2 / 3, abs=1e-6)
    assert float(focal_tversky_loss(half, target)) == pytest.approx((1 / 3) ** 0.75, abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.1, 0.9))
def test_focal_tversky_bounded_and_misses_cost_more(seed, p):
    g = torch.Generator().manual_seed(seed)
    target = (torch.rand(1, 1, 8, 8, generator=g) > 0.5).float()
    logits = torch.randn(1, 1, 8, 8, generator=g) * 3
    loss = float(focal_tversky_loss(logits, target))
    assert 0.0 <= loss <= 1.0
    # alpha = 0.7 > beta = 0.3: one missed crack pixel costs more than one false alarm
    k = int(target.sum())
    if 2 <= k <= 62:
        flat = target.flatten()
        crack, back = int(torch.nonzero(flat)[0]), int(torch.nonzero(1 - flat)[0])
        miss, alarm = flat.clone(), flat.clone()
        miss[crack], alarm[back] = 0.0, 1.0
        as_logits = lambda m: (m.view_as(target) * 2 - 1) * 30.0  # noqa: E731
        assert float(focal_tversky_loss(as_logits(miss), target)) > float(focal_tversky_loss(as_logits(alarm), target))


def _line_batch(n: int = 4, size: int = 32, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.5, 0.7, (n, 3, size, size)).astype(np.float32)
    y = np.zeros((n, 1, size, size), np.float32)
    for i in range(n):
        c = rng.integers(6, size - 6)
        if i % 2:
            x[i, :, :, c:c + 2] = 0.15
            y[i, 0, :, c:c + 2] = 1
        else:
            x[i, :, c:c + 2, :] = 0.15
            y[i, 0, c:c + 2, :] = 1
    return torch.from_numpy(x), torch.from_numpy(y)


def test_a_few_training_steps_reduce_the_loss():
    from damagemap.segment.losses import segmentation_loss

    torch.manual_seed(0)
    m = STRNet().train()
    opt = torch.optim.AdamW(m.parameters(), lr=3e-3)
    x, y = _line_batch()
    losses = []
    for _ in range(8):
        loss = segmentation_loss(m(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.8 * losses[0], losses


def test_loss_weights_select_the_terms():
    import torch.nn.functional as F

    from damagemap.segment.losses import segmentation_loss

    torch.manual_seed(1)
    logits, y = torch.randn(2, 1, 16, 16), (torch.rand(2, 1, 16, 16) > 0.8).float()
    bce = F.binary_cross_entropy_with_logits(logits, y)
    ft = focal_tversky_loss(logits, y, alpha=0.5, beta=0.5)
    assert torch.equal(segmentation_loss(logits, y, tversky_weight=0.0, bce_weight=1.0), bce)
    assert torch.allclose(segmentation_loss(logits, y, alpha=0.5, bce_weight=0.0), ft)
    assert torch.allclose(segmentation_loss(logits, y, alpha=0.5, tversky_weight=2.0, bce_weight=0.5),
                          2.0 * ft + 0.5 * bce)
    with pytest.raises(ValueError, match="both 0"):
        segmentation_loss(logits, y, tversky_weight=0.0, bce_weight=0.0)


def test_train_strnet_writes_loadable_fp16_weights(tmp_path):
    from PIL import Image

    from damagemap.segment.train import TrainConfig, train_strnet

    (tmp_path / "d" / "images").mkdir(parents=True)
    (tmp_path / "d" / "masks").mkdir()
    x, y = _line_batch(n=3, size=64)
    for i in range(3):
        Image.fromarray((x[i].numpy().transpose(1, 2, 0) * 255).astype(np.uint8)).save(tmp_path / "d" / "images" / f"{i:03d}.png")
        Image.fromarray((y[i, 0].numpy() * 255).astype(np.uint8)).save(tmp_path / "d" / "masks" / f"{i:03d}.png")
    out = tmp_path / "w.pt"
    hist = train_strnet(tmp_path / "d", out, log=None, config=TrainConfig(
        epochs=2, steps_per_epoch=2, batch=2, crop=32, threads=1, textures=[str(tmp_path / "d")]))
    assert len(hist) == 2 and all(np.isfinite(hist))
    blob = torch.load(out, weights_only=True)
    assert all(v.dtype == torch.float16 for v in blob["state_dict"].values() if v.is_floating_point())
    assert blob["meta"]["epoch"] == 2
    assert isinstance(load_model(out), STRNet)
    assert blob["meta"]["se_context"] == TrainConfig().se_context == SE_CONTEXT == load_model(out).se_context
    # resume continues from the saved epoch
    hist2 = train_strnet(tmp_path / "d", out, log=None, config=TrainConfig(
        epochs=3, steps_per_epoch=2, batch=2, crop=32, threads=1, resume=True))
    assert len(hist2) == 3 and hist2[:2] == hist
    # calibration stores a plain-float threshold that weights_only loading accepts
    from damagemap.segment.calibrate import calibrate_threshold

    t = calibrate_threshold(out, tmp_path / "d", thresholds=[0.3, 0.5, 0.7], log=None)
    assert t in (0.3, 0.5, 0.7)
    assert load_model(out).logit_bias == pytest.approx(np.log(t / (1 - t)))
    # the cut is stored with the SE context it was fitted under, and the file then runs under it
    calibrate_threshold(out, tmp_path / "d", thresholds=[0.3, 0.5, 0.7], se_context=0, log=None)
    assert torch.load(out, weights_only=True)["meta"]["se_context"] == 0 == load_model(out).se_context


def test_files_made_before_the_se_context_run_with_the_whole_window(tmp_path):
    save_weights(STRNet(), tmp_path / "old.pt", meta={"logit_bias": 0.1})        # no "se_context": pre-session 17
    save_weights(STRNet(), tmp_path / "new.pt", meta={"se_context": 160})
    assert load_model(tmp_path / "old.pt").se_context == 0
    assert load_model(tmp_path / "new.pt").se_context == 160
    assert load_model(None).se_context == SE_CONTEXT  # the shipped file was calibrated with it


def test_weights_round_trip_is_fp16_exact(tmp_path):
    m = STRNet().eval()
    save_weights(m, tmp_path / "a.pt", meta={"note": "x"})
    m2 = load_model(tmp_path / "a.pt")
    for (k, a), b in zip(m.state_dict().items(), m2.state_dict().values()):
        assert torch.equal(a.half().float() if a.is_floating_point() else a, b), k
    assert (tmp_path / "a.pt").stat().st_size < 6_000_000


@pytest.mark.parametrize("content", [b"", b"not a zip at all" * 10, "truncate"])
def test_corrupt_weights_raise_input_error(tmp_path, content):
    p = tmp_path / "bad.pt"
    if content == "truncate":
        save_weights(STRNet(), tmp_path / "good.pt")
        p.write_bytes((tmp_path / "good.pt").read_bytes()[:5000])
    else:
        p.write_bytes(content)
    with pytest.raises(InputError, match="bad.pt"):
        load_model(p)


def test_foreign_or_mismatched_weights_raise_input_error(tmp_path):
    torch.save({"something": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(InputError, match="not a damagemap STRNet"):
        load_model(tmp_path / "foreign.pt")
    torch.save({"format": "damagemap-strnet/2", "state_dict": {"head.0.weight": torch.zeros(1)}, "meta": {}},
               tmp_path / "partial.pt")
    with pytest.raises(InputError, match="do not fit"):
        load_model(tmp_path / "partial.pt")
    with pytest.raises(InputError, match="not found"):
        load_model(tmp_path / "missing.pt")


def test_warm_start_copies_only_tensors_of_the_same_name_and_shape(tmp_path):
    from damagemap.segment.train import init_matching

    src = STRNet()
    sd = {k: v.clone() for k, v in src.state_dict().items()}
    sd["stem.0.0.weight"] = torch.zeros(24, 3, 3, 3)    # the old full-resolution stem: other shape
    sd["old.only"] = torch.zeros(2)
    torch.save({"format": "damagemap-strnet/1", "state_dict": sd, "meta": {}}, tmp_path / "old.pt")
    dst = STRNet()
    n = init_matching(dst, tmp_path / "old.pt")
    assert n == len(src.state_dict()) - 1
    assert torch.equal(dst.encoder[9].body[0][0].weight, src.encoder[9].body[0][0].weight)
    assert not torch.equal(dst.stem[0][0].weight, src.stem[0][0].weight)
    with pytest.raises(InputError, match="x.pt"):
        (tmp_path / "x.pt").write_bytes(b"junk")
        init_matching(dst, tmp_path / "x.pt")


def test_first_session_weight_files_still_load(tmp_path):
    from damagemap.segment.legacy import STRNetV1

    old = STRNetV1().eval()
    sd = {k: v.half() if v.is_floating_point() else v for k, v in old.state_dict().items()}
    torch.save({"format": "damagemap-strnet/1", "state_dict": sd, "meta": {"logit_bias": 0.5}}, tmp_path / "v1.pt")
    m = load_model(tmp_path / "v1.pt")
    assert isinstance(m, STRNetV1) and m.logit_bias == 0.5
    with torch.no_grad():
        assert m(torch.rand(1, 3, 40, 56)).shape == (1, 1, 40, 56)  # its stride is 8
