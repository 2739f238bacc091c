"""PSMNU model: output shapes in train and eval mode, configuration checks, exportable cost volume."""
import pytest

torch = pytest.importorskip("torch")

from psmnu.model import build_model, get_config  # noqa: E402
from psmnu.model.cost_volume import concat_volume  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)  # tests run beside training; stay on one core
    yield
    torch.set_num_threads(old)


@pytest.mark.parametrize("config, size", [("small", (128, 160)), ("paper", (256, 256))])
def test_train_and_eval_shapes(config, size):
    overrides = {"max_disparity": 32} if config == "paper" else {}
    model = build_model(config, **overrides)
    x = torch.randn(1, 3, *size)
    disps, deltas = model(x, x)
    assert len(disps) == len(deltas) == 3
    assert all(d.shape == (1, *size) for d in disps + deltas)
    model.eval()
    with torch.no_grad():
        disp, delta = model(x, x)
    assert disp.shape == delta.shape == (1, *size)
    assert torch.isfinite(disp).all() and torch.isfinite(delta).all()
    assert 0 <= float(disp.min()) and float(disp.max()) <= model.cfg.max_disparity


def test_delta_starts_at_zero():
    model = build_model("small").eval()
    with torch.no_grad():
        _, delta = model(torch.randn(1, 3, 128, 128), torch.randn(1, 3, 128, 128))
    assert float(delta.abs().max()) == 0.0


def test_paper_config_is_psmnet_sized():
    cfg = get_config("paper")
    assert cfg.max_disparity == 256 and cfg.n_hourglass == 3 and len(cfg.spp_pools) == 4
    assert cfg.stage_blocks == (3, 16, 3, 3)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="multiple of 16"):
        get_config("small", max_disparity=100)
    with pytest.raises(ValueError, match="Invalid field"):
        get_config("small", widht=3)
    with pytest.raises(ValueError, match="Unknown model config"):
        get_config("huge")


def test_concat_volume_matches_shift_definition():
    left = torch.randn(1, 2, 3, 9)
    right = torch.randn(1, 2, 3, 9)
    vol = concat_volume(left, right, 4)
    assert vol.shape == (1, 4, 4, 3, 9)
    for d in range(4):
        assert torch.equal(vol[:, :2, d, :, d:], left[..., d:])
        assert torch.equal(vol[:, 2:, d, :, d:], right[..., : 9 - d])
        assert float(vol[:, :, d, :, :d].abs().sum()) == 0.0


@pytest.mark.parametrize("mode", ["full", "quarter"])
def test_exported_regression_equals_eager_softmax(mode, monkeypatch):
    """The written-out softmax of the exported graph gives torch's softmax-weighted means."""
    from psmnu.model.regression import regress
    torch.manual_seed(0)
    vol = 20 * torch.randn(1, 2, 8, 4, 6)  # large scores: the max subtraction must keep it finite
    eager = regress(vol, 32, (16, 24), mode)
    monkeypatch.setattr(torch.onnx, "is_in_onnx_export", lambda: True)
    exported = regress(vol, 32, (16, 24), mode)
    for a, b in zip(exported, eager):
        assert torch.isfinite(a).all() and torch.allclose(a, b, atol=1e-4)
