"""The first session's STRNet (:mod:`damagemap.segment.legacy`, weight format ``damagemap-strnet/1``)
must keep producing the same logits while its building blocks are shared with the current network.

``tests/data/strnet_v1_reference.pt`` holds an input and the logits the network gave for it before
the blocks were shared (legacy.py at commit 68da02c, torch 2.13.0, AVX512, 1 thread), with weights
filled by :func:`deterministic_state` (a function of each tensor's name and shape only, so it does
not depend on the order in which the modules create their parameters). Regenerate it only on
purpose: ``python tests/test_segment_legacy.py``.

On the machine kind and torch that made the file the logits must be equal bit for bit; elsewhere
(another CPU's kernels round differently) within 1e-5. "The machine kind" is the CPU's vendor and
its instruction-set flags (:func:`cpu_kind`), not torch's capability string alone: an AMD EPYC
host with avx512_vp2intersect reports "AVX512" like the host that made the file, and its logits
differ from the file's by 3e-7 (session 25). The file predates that key, so it is checked within
1e-5 everywhere until it is regenerated.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

REFERENCE = Path(__file__).resolve().parent / "data" / "strnet_v1_reference.pt"


def deterministic_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Every floating tensor of ``model.state_dict()`` filled from a generator seeded by its name,
    scaled so that activations stay O(1), and rounded to fp16 (so a /1 weight file holds it exactly)."""
    out = {}
    for name, v in model.state_dict().items():
        if not v.is_floating_point():
            out[name] = v.clone()
            continue
        g = torch.Generator().manual_seed(zlib.crc32(name.encode()))
        n = torch.randn(v.shape, generator=g)
        leaf = name.rsplit(".", 1)[-1]
        if leaf == "running_var":
            x = 0.5 + torch.rand(v.shape, generator=g)
        elif v.ndim == 0 or (v.ndim == 1 and leaf == "weight"):   # Swish beta, BatchNorm scale
            x = 1.0 + 0.1 * n
        elif v.ndim == 1:                                         # biases, running means
            x = 0.1 * n
        else:                                                     # conv weights: 1/sqrt(fan-in)
            x = n / (v[0].numel() ** 0.5)
        out[name] = x.half().float()
    return out


def reference_input() -> torch.Tensor:
    return torch.rand(2, 3, 48, 64, generator=torch.Generator().manual_seed(1))


def logits(model: torch.nn.Module, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """Eval-mode logits (no grad) and train-mode logits (batch statistics) of ``x``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            ev = model.eval()(x)
            tr = model.train()(x)
        model.eval()
    finally:
        torch.set_num_threads(threads)
    return {"eval": ev, "train": tr}


def _legacy_net():
    from damagemap.segment.legacy import STRNetV1

    net = STRNetV1()
    net.load_state_dict(deterministic_state(net), strict=True)
    return net


def cpu_kind() -> str:
    """The CPU's vendor and its vector instruction-set flags (what picks torch's kernels), from
    /proc/cpuinfo; torch's capability string where that file is absent."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return torch.backends.cpu.get_cpu_capability()
    fields = dict(line.split(":", 1) for line in info.splitlines()[:40] if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    isa = sorted(f for f in fields.get("flags", "").split() if f.startswith(("avx", "amx", "fma", "f16c", "sse")))
    return f"{fields.get('vendor_id', '?')} {' '.join(isa)}"


def _assert_same(got: torch.Tensor, want: torch.Tensor, ref: dict) -> None:
    same_machine = (ref["torch"] == torch.__version__ and ref["cpu"] == torch.backends.cpu.get_cpu_capability()
                    and ref.get("cpu_kind") == cpu_kind())
    assert got.shape == want.shape
    if same_machine:
        assert torch.equal(got, want), f"max |diff| {(got - want).abs().max().item():.3g}"
    else:
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


@pytest.fixture(scope="module")
def reference() -> dict:
    return torch.load(REFERENCE, weights_only=True)


def test_legacy_net_reproduces_the_reference_logits(reference):
    got = logits(_legacy_net(), reference["input"])
    assert reference["eval"].abs().max() > 0.1 and reference["eval"].std() > 0.01   # a real signal
    _assert_same(got["eval"], reference["eval"], reference)
    _assert_same(got["train"], reference["train"], reference)


def test_format_1_weight_file_loads_to_the_same_logits(tmp_path, reference):
    from damagemap.segment.legacy import STRNetV1
    from damagemap.segment.weights import LEGACY_FORMAT, load_model

    net = _legacy_net()
    sd = {k: v.half() if v.is_floating_point() else v for k, v in net.state_dict().items()}
    torch.save({"format": LEGACY_FORMAT, "state_dict": sd, "meta": {"logit_bias": 0.25}}, tmp_path / "v1.pt")
    loaded = load_model(tmp_path / "v1.pt")
    assert isinstance(loaded, STRNetV1) and loaded.logit_bias == 0.25
    _assert_same(logits(loaded, reference["input"])["eval"], reference["eval"], reference)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4, width=32, allow_subnormal=True), min_size=1, max_size=300))
def test_fused_hard_activations_equal_the_first_sessions_formulas(values):
    """The first network wrote H-swish and H-sigmoid out as ``x * relu6(x + 3) / 6`` and
    ``relu6(x + 3) / 6``; it now uses the blocks' fused kernels, which must give the same floats."""
    from damagemap.segment.blocks import HSigmoid, HSwish

    relu6 = torch.nn.functional.relu6
    x = torch.tensor(values + [-3.0, 3.0, 0.0, -0.0, 1.0 / 3.0], dtype=torch.float32).repeat(40)  # > one SIMD width
    assert torch.equal(HSigmoid()(x), relu6(x + 3.0) / 6.0)
    with torch.no_grad():                                  # the in-place path used at inference
        assert torch.equal(HSwish()(x.clone()), x * relu6(x + 3.0) / 6.0)
    assert torch.equal(HSwish()(x), x * relu6(x + 3.0) / 6.0)


def test_legacy_builds_from_the_shared_blocks():
    from damagemap.segment import blocks, legacy

    net = legacy.STRNetV1()
    assert all(type(m) is blocks.STRModule for m in net.encoder)
    assert type(net.att1) is blocks.AttentionBlock and type(net.att2) is blocks.AttentionBlock


def _write_reference() -> None:
    x = reference_input()
    out = logits(_legacy_net(), x)
    REFERENCE.parent.mkdir(exist_ok=True)
    torch.save({"input": x, **out, "torch": str(torch.__version__), "cpu": torch.backends.cpu.get_cpu_capability(),
                "cpu_kind": cpu_kind()}, REFERENCE)
    print(f"wrote {REFERENCE}: eval logits {tuple(out['eval'].shape)}, |max| {out['eval'].abs().max():.3f}")


if __name__ == "__main__":
    _write_reference()
