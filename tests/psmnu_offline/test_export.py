"""ONNX export of a tiny model: parity with torch, metadata round trip, loud failure on mismatch."""
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from psmnu.export import ExportError, export_onnx, model_metadata, parity_check  # noqa: E402
from psmnu.model import build_model  # noqa: E402

SIZE = (128, 128)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = build_model("small", max_disparity=32).eval()
    for c in model.classifiers:  # non-trivial delta so its parity is tested too
        torch.nn.init.normal_(c[-1].weight, std=0.05)
    data = "synth@19+sceneflow:/home/someone/shared/data/sceneflow%0.5"
    meta = model_metadata(model, {"iteration": 7, "meta": {"data": data}, "sigma_scale": 1.5}, SIZE)
    path = str(tmp_path_factory.mktemp("onnx") / "tiny.onnx")
    export_onnx(model, path, SIZE, 18, meta)
    return model, path


def test_parity_and_outputs(exported):
    model, path = exported
    rng = np.random.default_rng(0)
    pair = tuple(rng.standard_normal((1, 3) + SIZE).astype(np.float32) for _ in range(2))
    diffs = parity_check(model, path, [pair])
    assert diffs[0]["disparity_max_abs"] < 1e-2
    proto = onnx.load(path)
    assert [i.name for i in proto.graph.input] == ["left", "right"]
    assert [o.name for o in proto.graph.output] == ["disparity", "log_variance"]
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17


def test_metadata_round_trip(exported):
    _, path = exported
    meta = {p.key: p.value for p in onnx.load(path).metadata_props}
    assert (int(meta["input_height"]), int(meta["input_width"])) == SIZE
    assert int(meta["max_disparity"]) == 32 and meta["channel_order"] == "RGB"
    assert json.loads(meta["mean"]) == pytest.approx([0.485, 0.456, 0.406])
    assert float(meta["sigma_scale"]) == 1.5
    assert meta["training_data"] == "synth@19+sceneflow:sceneflow%0.5"  # no machine path
    assert meta["training_iterations"] == "7" and meta["config"] == "small"


def test_parity_failure_is_loud(exported):
    model, path = exported
    other = build_model("small", max_disparity=32).eval()
    for p in other.parameters():
        torch.nn.init.normal_(p, std=0.3)
    pair = tuple(np.random.default_rng(1).standard_normal((1, 3) + SIZE).astype(np.float32) for _ in range(2))
    with pytest.raises(ExportError, match="differs from torch"):
        parity_check(other, path, [pair])


def test_rejects_bad_size(exported):
    model, _ = exported
    with pytest.raises(ValueError, match="multiples of 32"):
        export_onnx(model, "unused.onnx", (100, 128))


def test_no_build_machine_path_in_the_file(exported):
    # the exporter records each node's Python stack trace, with this machine's absolute paths
    import pathlib
    _, path = exported
    blob = pathlib.Path(path).read_bytes()
    here = str(pathlib.Path(__file__).resolve().parents[2]).encode()
    assert here not in blob and b"stack_trace" not in blob


def test_the_shipped_model_holds_no_machine_path():
    import pathlib
    from hrstereo.guidance import DEFAULT_MODEL
    blob = pathlib.Path(DEFAULT_MODEL).read_bytes()
    assert b"stack_trace" not in blob and b"/shared/data/" not in blob
