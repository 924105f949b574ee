"""Networks: attention across a ray's samples makes a sample's density depend on its ray; presets build."""

import pytest
import torch

from damagemap.field.attention import RayAttention
from damagemap.field.config import PRESETS, FieldConfig, preset_config
from damagemap.field.model import FieldModel
from damagemap.field.networks import RadianceField

torch.set_num_threads(1)
SMALL = dict(levels=4, log2_table=10, base_res=4, max_res=32, hidden=32, layers=4, hidden_color=32, layers_color=4)


def _perturbed_density(attention: bool) -> float:
    torch.manual_seed(0)
    net = RadianceField(**SMALL, attention=attention, heads=8)
    torch.nn.init.uniform_(net.grid.table, -1.0, 1.0)  # features that differ between points
    if attention:  # a freshly initialised block is the identity: give it weights
        for block in (net.dann_a.attention, net.dann_b.attention):
            torch.nn.init.normal_(block.out.weight, std=0.3)
    pts = torch.rand(2, 6, 3)
    moved = pts.clone()
    moved[:, 5] = torch.rand(2, 3)  # move the last sample of each ray only
    d0, _ = net.density(pts)
    d1, _ = net.density(moved)
    return float((d0[:, :5] - d1[:, :5]).abs().max())


def test_attention_makes_density_depend_on_the_other_samples():
    assert _perturbed_density(False) == 0.0
    assert _perturbed_density(True) > 1e-6


def test_attention_starts_as_identity_and_has_finite_gradients():
    att = RayAttention(32, heads=8)
    x = torch.randn(3, 7, 32, requires_grad=True) * 1e3
    y = att(x)
    assert torch.allclose(y, x)
    x2 = torch.randn(3, 7, 32, requires_grad=True)
    torch.nn.init.normal_(att.out.weight)
    (att(x2 * 1e4).sum()).backward()
    assert torch.isfinite(x2.grad).all() and all(torch.isfinite(p.grad).all() for p in att.parameters())
    with pytest.raises(ValueError, match="divisible"):
        RayAttention(30, heads=8)


@pytest.mark.parametrize("name", ["nerfacto", "modified-1", "modified-2", "abm", "fast"])
def test_every_preset_builds_and_renders_a_few_rays(name):
    cfg = preset_config(name)
    # shrink tables and sample counts so the test is fast; the structure (attention, layers) stays
    cfg = cfg.with_overrides({"log2_table": 12, "proposal_log2_table": 10, "proposal_samples_1": 16,
                              "proposal_samples_2": 8, "nerf_samples": 8})
    model = FieldModel(cfg, num_images=3)
    assert (model.field.dann_a.attention is not None) == (name == "abm")
    o = torch.zeros(4, 3)
    d = torch.nn.functional.normalize(torch.randn(4, 3), dim=-1)
    out = model(o, d, torch.tensor([0, 1, 2, 0]), training=True)
    (out["rgb"].sum() + out["depth"].sum()).backward()
    assert out["rgb"].shape == (4, 3) and torch.isfinite(out["rgb"]).all()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())


def test_table4_presets():
    m1, m2, abm = PRESETS["modified-1"], PRESETS["modified-2"], PRESETS["abm"]
    assert (m1["rays_per_batch"], m1["proposal_samples_1"], m1["proposal_samples_2"], m1["nerf_samples"]) == (8192, 256, 128, 64)
    assert (m2["rays_per_batch"], m2["proposal_samples_1"], m2["proposal_samples_2"], m2["nerf_samples"]) == (16384, 512, 512, 64)
    assert m2["appearance_dim"] == 128 and abm["attention"] and abm["layers"] == 4 and abm["hidden"] == 256
    assert FieldConfig.from_dict(preset_config("abm").to_dict()) == preset_config("abm")


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_sh_degree_sets_how_much_colour_depends_on_direction(degree):
    torch.manual_seed(0)
    net = RadianceField(**SMALL, sh_degree=degree)
    torch.nn.init.uniform_(net.grid.table, -1.0, 1.0)
    assert net.dann_b.hidden[0].in_features == (degree + 1) ** 2 + 15
    pts = torch.rand(3, 5, 3)
    dirs = torch.nn.functional.normalize(torch.randn(3, 3), dim=-1)
    _, rgb_a = net(pts, dirs)
    _, rgb_b = net(pts, -dirs)
    change = float((rgb_a - rgb_b).abs().max())
    assert (change == 0.0) if degree == 0 else (change > 1e-4)
    with pytest.raises(ValueError, match="sh_degree"):
        RadianceField(**SMALL, sh_degree=4)
