"""psmnu adapt: the photometric terms, the proxy labels, the ONNX weights read back, and a few
real iterations with resume."""
import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from psmnu.photometric import photometric_loss, smoothness_loss, warp_right_to_left  # noqa: E402

SHIPPED = Path(__file__).resolve().parents[2] / "runtime" / "hrstereo" / "models" / "psmnu_small.onnx"


def _texture(h=48, w=96, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), 1.0)
    return torch.from_numpy(img.transpose(2, 0, 1).copy())[None]


def test_photometric_loss_is_zero_for_a_perfect_warp_and_grows_with_the_shift():
    right = _texture()
    left = torch.roll(right, 6, dims=3)  # left(x) = right(x - 6) away from the wrapped columns
    d = torch.full((1, 48, 96), 6.0)
    losses = [float(photometric_loss(left, right, d + e)) for e in (0.0, 0.5, 1.0, 3.0)]
    assert losses[0] < 1e-6
    assert all(b > a for a, b in zip(losses, losses[1:])), losses
    assert losses[1] > 0.02  # half a pixel off already shows on this texture (measured 0.05)
    warped, inside = warp_right_to_left(right, d)
    assert not inside[..., :6].any() and inside[..., 6:].all()
    torch.testing.assert_close(warped[..., 6:], left[..., 6:])


def test_smoothness_is_zero_when_flat_and_cheaper_at_image_edges():
    image = torch.zeros(1, 3, 32, 64)
    image[..., 32:] = 1.0  # an edge in the image at x = 32
    flat = torch.full((1, 32, 64), 10.0)
    assert float(smoothness_loss(flat, image)) == 0.0
    at_edge, off_edge = flat.clone(), flat.clone()
    at_edge[..., 32:] = 20.0
    off_edge[..., 16:] = 20.0
    assert float(smoothness_loss(at_edge, image)) < 0.5 * float(smoothness_loss(off_edge, image))
    # scaling the disparity does not lower the term (it is divided by its mean)
    assert float(smoothness_loss(2 * off_edge, image)) == pytest.approx(
        float(smoothness_loss(off_edge, image)), rel=1e-5)


def _scene(seed, h=192, w=256):
    from hrstereo.synthetic import make_scene
    return make_scene(h, w, seed=seed, min_disparity=4, max_disparity=28)


def test_proxy_labels_are_the_confident_left_right_consistent_matches():
    from hrstereo.pipeline import Pipeline
    from psmnu.proxy import proxy_labels
    s = _scene(11, 240, 320)
    labels = proxy_labels(s.left, s.right, 32, 0.9)
    full = Pipeline(guide="coarse", num_disparities=32, min_confidence=0).process(s.left, s.right)
    lab = np.isfinite(labels)
    # exactly the matched pixels (they passed the left-right check) that are confident enough
    np.testing.assert_array_equal(lab, np.isfinite(full.disparity_dense) & (full.confidence >= 0.9))
    np.testing.assert_array_equal(labels[lab], full.disparity_dense[lab])
    matched = np.isfinite(full.disparity_dense)
    ok = lambda m: (np.abs(full.disparity_dense[m] - s.disparity_visible[m]) <= 1).mean()  # noqa: E731
    occluded = lambda m: (m & s.occlusion).sum() / s.occlusion.sum()  # noqa: E731
    # measured: 88.5% labelled, 99.1% of them within 1 px against 95.5% of every match, and 7.2%
    # of the occluded pixels labelled against 41% matched
    assert lab.mean() > 0.8 and ok(lab) > 0.985 and ok(lab) > ok(matched) + 0.03
    assert occluded(lab) < 0.1 and occluded(lab) < 0.25 * occluded(matched)
    stricter = np.isfinite(proxy_labels(s.left, s.right, 32, 0.97))
    assert stricter.sum() < lab.sum() and not (stricter & ~lab).any()
    from hrstereo.eval.methods import sgbm_disparity
    agreed = proxy_labels(s.left, s.right, 32, 0.9, agree_with_sgbm=True)
    kept = np.isfinite(agreed)
    sgbm = sgbm_disparity(s.left, s.right, 32)
    assert kept.sum() < lab.sum() and not (kept & ~lab).any()
    assert np.all(np.abs(agreed[kept] - sgbm[kept]) <= 1)
    np.testing.assert_array_equal(agreed[kept], labels[kept])
    with pytest.raises(ValueError, match="min_confidence"):
        proxy_labels(s.left, s.right, 32, 0)


@pytest.fixture(scope="module")
def folded_onnx(tmp_path_factory):
    """A tiny model with batch norms that do something, exported as psmnu export does."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxscript")
    from psmnu.export import export_onnx, model_metadata
    from psmnu.model import build_model
    torch.manual_seed(0)
    model = build_model("small", max_disparity=32)
    g = torch.Generator().manual_seed(1)
    for m in model.modules():
        if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            n = m.num_features
            m.weight.data = 0.8 + 0.4 * torch.rand(n, generator=g)
            m.bias.data = 0.05 * torch.randn(n, generator=g)
            m.running_mean = 0.05 * torch.randn(n, generator=g)
            m.running_var = 0.8 + 0.4 * torch.rand(n, generator=g)
    for c in model.classifiers:
        torch.nn.init.normal_(c[-1].weight, std=0.01)
    model.eval()
    path = tmp_path_factory.mktemp("onnx") / "tiny.onnx"
    meta = model_metadata(model, {"iteration": 3, "meta": {"data": "synth"}, "sigma_scale": 1.25},
                          (128, 128))
    export_onnx(model, str(path), (128, 128), 18, meta)
    return model, path


def test_an_exported_model_reads_back_into_torch(folded_onnx, tmp_path):
    import onnxruntime as ort
    from psmnu.adapt import load_source
    model, path = folded_onnx
    back, state = load_source(str(path))
    assert state["sigma_scale"] == 1.25 and state["iteration"] == 3
    rng = np.random.default_rng(0)
    left = rng.standard_normal((1, 3, 128, 128)).astype(np.float32)
    right = np.roll(left, -5, axis=3)
    want = ort.InferenceSession(str(path)).run(None, {"left": left, "right": right})
    with torch.no_grad():
        got = back(torch.from_numpy(left), torch.from_numpy(right))
        orig = model(torch.from_numpy(left), torch.from_numpy(right))
    for w, g, o in zip(want, got, orig):
        # measured: 3e-4 px of disparity and 5e-4 of log_variance from onnxruntime (7e-6 px for
        # the shipped model), as close as the unfolded original (4e-4, 5e-4); a weight in the
        # wrong place, or a batch norm left out, is off by pixels
        np.testing.assert_allclose(g.numpy(), w, rtol=0, atol=2e-3)
        assert np.abs(g.numpy() - o.numpy()).max() <= 2 * np.abs(w - o.numpy()).max() + 1e-5
    import onnx
    bare = onnx.load(str(path))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    with pytest.raises(ValueError, match="not a PSMNU model"):
        load_source(str(tmp_path / "bare.onnx"))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """Two generated pairs in the Middlebury layout and a tiny trained-from-scratch source."""
    from psmnu.model import build_model
    from psmnu.train import save_checkpoint
    root = tmp_path_factory.mktemp("adapt")
    for seed in (21, 22):
        s = _scene(seed)
        (root / "pairs" / f"scene{seed}").mkdir(parents=True)
        cv2.imwrite(str(root / "pairs" / f"scene{seed}" / "im0.png"), s.left[..., ::-1])
        cv2.imwrite(str(root / "pairs" / f"scene{seed}" / "im1.png"), s.right[..., ::-1])
    torch.manual_seed(0)
    model = build_model("small", max_disparity=32)
    save_checkpoint(root / "source.pt", model, torch.optim.Adam(model.parameters()), None, 5,
                    {"data": "synth"}, sigma_scale=1.5)
    return root


def _opts(root, out, iters, resume=False, lr=1e-3):
    return argparse.Namespace(pairs=[str(root / "pairs")], source=str(root / "source.pt"),
                              out=str(out), iters=iters, crop=(128, 128), lr=lr,
                              weights=(1.0, 1.0, 0.1), label_confidence=0.9, resume=resume,
                              seed=0, ckpt_minutes=5.0, threads=1, progress=False)


def test_adapt_lowers_its_loss_and_writes_an_exportable_checkpoint(tiny_run, tmp_path):
    from psmnu.adapt import _step_loss, adapt, find_pairs, load_source, prepare_pairs, sample
    from psmnu.export import load_trained
    assert adapt(_opts(tiny_run, tmp_path / "run", 12)) == 12
    before, _ = load_source(str(tiny_run / "source.pt"))
    after, state = load_trained(str(tmp_path / "run" / "last.pt"))
    assert state["iteration"] == 5 + 12 and state["adapt_iteration"] == 12
    assert state["sigma_scale"] == 1.5 and state["meta"]["adapted_on"] == ["pairs"]
    assert state["meta"]["batch_norm_frozen"] is True  # so that psmnu train --init keeps them
    pairs = prepare_pairs(find_pairs([tiny_run / "pairs"]), 32)
    assert [p.name for p in pairs] == ["pairs/scene21", "pairs/scene22"]
    # the pairs at the network's scale: 192x256 fits 384x512 as it is (the runtime's guide
    # never enlarges a pair)
    assert pairs[0].left.shape == (192, 256, 3)
    from psmnu.export import model_metadata
    meta = model_metadata(after, state, (384, 512))
    assert meta["adapted_on"] == "pairs" and meta["adapt_iterations"] == 12
    assert meta["sigma_scale"] == "1.5" and meta["training_iterations"] == 17
    loss = lambda m: np.mean([float(_step_loss(m, *sample(pairs, k, 7, (128, 128)),  # noqa: E731
                                               (1.0, 1.0, 0.1))[0].detach()) for k in range(4)])
    # measured on other crops than the run's (seed 7): 148 -> 11.5 (an untrained source, whose
    # Eq. 2 term is large); a loss whose gradient does not reach the weights leaves it as it was
    assert loss(after) < 0.2 * loss(before)


def test_the_photometric_term_alone_teaches_disparity(tiny_run, tmp_path):
    # no labels at all (weights 0 1 0.1): the right view warped by the prediction must come to
    # look more like the left one; a disparity cut off from the loss's graph leaves it as it was
    from psmnu.adapt import _step_loss, adapt, find_pairs, load_source, prepare_pairs, sample
    from psmnu.export import load_trained
    opts = _opts(tiny_run, tmp_path / "photo", 16)
    opts.weights = (0.0, 1.0, 0.1)
    adapt(opts)
    pairs = prepare_pairs(find_pairs([tiny_run / "pairs"]), 32)
    photo = lambda m: np.mean([_step_loss(m, *sample(pairs, k, 7, (128, 128)),  # noqa: E731
                                          (0.0, 1.0, 0.1))[1][1] for k in range(4)])
    before, _ = load_source(str(tiny_run / "source.pt"))
    after, _ = load_trained(str(tmp_path / "photo" / "last.pt"))
    # measured: 0.179 -> 0.163 in 16 iterations; with no gradient reaching the disparity the
    # weights would not move at all
    assert photo(after) < 0.96 * photo(before)


def test_a_resumed_run_sees_the_same_samples_and_ends_with_the_same_weights(tiny_run, tmp_path):
    from psmnu.adapt import adapt, find_pairs, prepare_pairs, sample
    from psmnu.export import load_trained
    pairs = prepare_pairs(find_pairs([tiny_run / "pairs"]), 32)
    a, b = sample(pairs, 3, 0, (128, 128)), sample(pairs, 3, 0, (128, 128))
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y, equal_nan=True)
    assert not torch.equal(sample(pairs, 4, 0, (128, 128))[0], a[0])
    adapt(_opts(tiny_run, tmp_path / "straight", 4))
    adapt(_opts(tiny_run, tmp_path / "stopped", 2))
    adapt(_opts(tiny_run, tmp_path / "stopped", 4, resume=True))
    straight, _ = load_trained(str(tmp_path / "straight" / "last.pt"))
    resumed, state = load_trained(str(tmp_path / "stopped" / "last.pt"))
    assert state["adapt_iteration"] == 4 and state["iteration"] == 5 + 4
    for (k, p), q in zip(straight.state_dict().items(), resumed.state_dict().values()):
        torch.testing.assert_close(q, p, msg=k)
    rows = (tmp_path / "stopped" / "adapt.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["0", "1", "2", "3"]
    straight_rows = (tmp_path / "straight" / "adapt.csv").read_text().splitlines()[1:]
    # the same losses at every iteration (all but the seconds per iteration)
    assert [r.split(",")[:5] for r in rows] == [r.split(",")[:5] for r in straight_rows]


def test_a_resume_with_another_proxy_loss_is_refused(tiny_run, tmp_path):
    from psmnu.adapt import adapt
    from psmnu.export import load_trained
    opts = _opts(tiny_run, tmp_path / "lap", 1)
    opts.proxy_loss = "laplace"
    adapt(opts)
    _, state = load_trained(str(tmp_path / "lap" / "last.pt"))
    assert state["meta"]["proxy_loss"] == "laplace"
    with pytest.raises(ValueError, match="proxy_loss laplace, not gaussian"):
        adapt(_opts(tiny_run, tmp_path / "lap", 2, resume=True))


def test_bad_arguments_are_refused_before_any_work(tmp_path):
    from psmnu.cli import main
    for crop, message in ((("100", "128"), "multiple of 32"), (("96", "96"), "at least 128 px")):
        # checked against the model's own smallest input, before any pair is read or labelled
        with pytest.raises(SystemExit, match=message):
            main(["adapt", "--pairs", str(tmp_path / "nope"), "--from", str(SHIPPED), "--out",
                  str(tmp_path / "o"), "--crop", *crop])
        assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit, match=r"--pairs .*nope: no such folder"):
        main(["adapt", "--pairs", str(tmp_path / "nope"), "--from",
              str(SHIPPED), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit, match="no stereo pair"):
        main(["adapt", "--pairs", str(tmp_path), "--from",
              str(SHIPPED), "--out", str(tmp_path / "o")])
