"""Loss: the paper's Eq. 2 against a value worked by hand, masking, variants."""
import math

import pytest

torch = pytest.importorskip("torch")

from psmnu.loss import pixel_loss, psmnu_loss, valid_mask  # noqa: E402


def test_eq2_hand_value():
    # Two valid pixels: errors 2 and 0, deltas ln 2 and 0.
    # L = 1/(2N) sum E exp(-delta) + 1/(2N) sum delta = 1/4 (4/2 + 0) + 1/4 (ln 2 + 0)
    disp = torch.tensor([[[3.0, 5.0, 9.0]]])
    gt = torch.tensor([[[1.0, 5.0, float("nan")]]])
    delta = torch.tensor([[[math.log(2.0), 0.0, 7.0]]])
    mask = valid_mask(gt, 192)
    assert mask.tolist() == [[[True, True, False]]]
    expected = 0.25 * 2.0 + 0.25 * math.log(2.0)
    assert pixel_loss(disp, delta, gt, mask) == pytest.approx(expected, rel=1e-6)


def test_output_weights_and_range_mask():
    gt = torch.tensor([[[1.0, 200.0]]])  # the second pixel is beyond max disparity
    zero = torch.zeros(1, 1, 2)
    d = [gt.clone(), gt.clone(), gt + torch.tensor([[[2.0, 50.0]]])]
    loss = psmnu_loss(d, [zero] * 3, gt, 192)
    # Only the last output errs (by 2 px at the one valid pixel): 1.0 * 0.5 * 4.
    assert float(loss) == pytest.approx(2.0)


def test_no_valid_pixel_gives_zero_with_gradient():
    d = torch.zeros(1, 2, 2, requires_grad=True)
    loss = psmnu_loss([d], [d], torch.full((1, 2, 2), float("nan")), 192)
    loss.backward()
    assert float(loss.detach()) == 0.0 and d.grad is not None


@pytest.mark.parametrize("kind", ["laplace", "smoothl1", "warmup"])
def test_variants_are_finite_and_differentiable(kind):
    disp = torch.tensor([[[3.0, 5.0]]], requires_grad=True)
    delta = torch.tensor([[[0.5, -0.5]]], requires_grad=True)
    gt = torch.tensor([[[1.0, 5.5]]])
    loss = pixel_loss(disp, delta, gt, valid_mask(gt, 192), kind)
    loss.backward()
    assert torch.isfinite(loss.detach()) and disp.grad.abs().sum() > 0


def test_laplace_hand_value():
    disp = torch.tensor([[[3.0]]])
    gt = torch.tensor([[[1.0]]])
    delta = torch.tensor([[[2.0]]])
    loss = pixel_loss(disp, delta, gt, valid_mask(gt, 192), "laplace")
    assert float(loss) == pytest.approx(2.0 * math.exp(-1.0) + 1.0)


def test_unknown_kind():
    with pytest.raises(ValueError, match="loss kind"):
        pixel_loss(torch.zeros(1), torch.zeros(1), torch.ones(1), torch.ones(1, dtype=bool), "l2")
