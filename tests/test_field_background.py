"""Background models of the field: which colour takes the transmittance left at ``far``."""

import pytest
import torch

from damagemap.field.config import preset_config
from damagemap.field.model import BACKGROUNDS, FieldModel
from damagemap.field.sampling import Spacing

torch.set_num_threads(1)


def _model(background: str) -> FieldModel:
    torch.manual_seed(0)
    cfg = preset_config("fast").with_overrides({"log2_table": 10, "proposal_log2_table": 9, "levels": 4,
                                                "max_res": 32, "proposal_samples_1": 8, "proposal_samples_2": 6,
                                                "nerf_samples": 5, "background": background, "far": 4.0})
    return FieldModel(cfg, num_images=2)


def _transparent(model: FieldModel) -> FieldModel:
    """Zero density everywhere (the last bias drives trunc_exp to ~exp(-101)): every ray sees only the background."""
    with torch.no_grad():
        model.field.dann_a.head.bias[0] = -100.0
    return model


def _rays(n=5):
    torch.manual_seed(1)
    return torch.zeros(n, 3), torch.nn.functional.normalize(torch.randn(n, 3), dim=-1), torch.zeros(n, dtype=torch.long)


def test_last_sample_background_is_the_colour_of_each_rays_last_sample():
    model = _transparent(_model("last_sample"))
    o, d, idx = _rays()
    with torch.no_grad():
        out = model(o, d, idx, training=False)
        assert float(out["accumulation"].max()) < 1e-6
        # the colour of an empty ray must be exactly the field's colour at its last sample's midpoint
        t = Spacing(model.cfg.spacing, *model.ray_range(o, d)).to_t(out["bins"])
        last = o + d * (0.5 * (t[:, -1] + t[:, -2]))[:, None]
        _, rgb = model.field(model.to_grid(last[:, None, :]), d, None)
    assert torch.allclose(out["rgb"], rgb[:, 0], atol=1e-6)
    assert float((out["rgb"] - out["rgb"].mean(0)).abs().max()) > 1e-4  # not one colour for all rays


def test_random_background_is_random_in_training_and_last_sample_at_inference():
    model = _transparent(_model("random"))
    o, d, idx = _rays(64)
    a = model(o, d, idx, training=True)["rgb"]
    b = model(o, d, idx, training=True)["rgb"]
    assert float((a - b).abs().mean()) > 0.1  # two draws of U(0, 1)^3 colours differ by ~1/3 on average
    assert 0.3 < float(a.mean()) < 0.7
    inference = model(o, d, None, training=False)["rgb"]
    reference = _transparent(_model("last_sample"))(o, d, None, training=False)["rgb"]
    assert torch.allclose(inference, reference, atol=1e-6)


@pytest.mark.parametrize("background", BACKGROUNDS)
def test_every_background_gives_finite_gradients_to_the_colour_network(background):
    model = _model(background)
    o, d, idx = _rays(16)
    out = model(o, d, idx, training=True)
    out["rgb"].sum().backward()
    grads = [p.grad for p in model.field.dann_b.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert out["rgb"].shape == (16, 3) and bool(((out["rgb"] >= 0) & (out["rgb"] <= 1)).all())


def test_unknown_background_is_refused():
    with pytest.raises(ValueError, match="last_sample"):
        _model("grey")


def test_auto_uses_nerfactos_far_plane_and_last_sample_background_when_unbounded():
    from damagemap.field.config import AUTO_FAR_UNBOUNDED, FieldConfig, resolve_auto

    base = FieldConfig()
    unbounded = resolve_auto(base, gsd_field=0.002, depth_range_field=(0.5, 4.0), bounded=False, exposure_varies=False)
    assert unbounded.far == AUTO_FAR_UNBOUNDED == 1000.0 and unbounded.background == "last_sample"
    assert unbounded.contract and unbounded.near == pytest.approx(0.4)
    bounded = resolve_auto(base, gsd_field=0.002, depth_range_field=(0.5, 4.0), bounded=True, exposure_varies=False)
    assert bounded.far == 4.0 and bounded.background == base.background and not bounded.contract
    assert preset_config("nerfacto").background == "last_sample" and preset_config("nerfacto").far == 1000.0


def test_outside_region_marks_depths_beyond_the_unit_cube():
    import numpy as np

    from damagemap.cameras import Camera, look_at
    from damagemap.field.frame import FieldFrame
    from damagemap.field.inference import outside_region

    cam = Camera(8, 6, 10.0, 10.0, 4.0, 3.0, look_at(np.array([0.0, -3.0, 0.0]), np.zeros(3)))
    frame = FieldFrame(np.zeros(3), 0.5)  # the region is the cube of half-size 2 scene units
    z = np.full((6, 8), 3.0, dtype=np.float32)  # the plane y = 0 through the centre: inside
    z[0, 0] = 4.5  # y = 1.5 (<= 2 even off-axis): inside
    z[1, 1] = 5.5  # y = 2.5: outside
    z[2, 2] = np.nan
    out = outside_region(z, cam, frame)
    assert out.shape == (6, 8) and out[1, 1] and not out[0, 0] and not out[2, 2]
    assert int(out.sum()) == 1
