"""Tiny ONNX models with PSMNU's interface, built with the onnx helper API (no torch)."""
import json

import onnx
from onnx import TensorProto, helper

MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def build_model(path, *, height=64, width=96, mode="constant", disparity=10.0, log_variance=0.0,
                metadata=None, input_names=("left", "right"), max_disparity=32):
    """Write a model: ``disparity`` is a constant (``mode="constant"``) or the normalised first
    channel of ``left`` (``mode="echo"``); ``log_variance`` is a constant."""
    a, b = input_names
    inputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, 3, height, width]) for n in (a, b)]
    outputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, height, width])
               for n in ("disparity", "log_variance")]
    init = [helper.make_tensor("idx0", TensorProto.INT64, [], [0]),
            helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
            helper.make_tensor("c_disp", TensorProto.FLOAT, [], [float(disparity)]),
            helper.make_tensor("c_lv", TensorProto.FLOAT, [], [float(log_variance)])]
    nodes = [helper.make_node("Gather", [a, "idx0"], ["ch0"], axis=1),       # (1, H, W)
             helper.make_node("Gather", [b, "idx0"], ["ch0r"], axis=1),
             helper.make_node("Mul", ["ch0", "zero"], ["z"]),
             helper.make_node("Mul", ["ch0r", "zero"], ["zr"]),
             helper.make_node("Add", ["z", "zr"], ["zz"]),
             helper.make_node("Add", ["zz", "c_lv"], ["log_variance"])]
    if mode == "echo":
        nodes.append(helper.make_node("Add", ["ch0", "zr"], ["disparity"]))
    else:
        nodes.append(helper.make_node("Add", ["zz", "c_disp"], ["disparity"]))
    graph = helper.make_graph(nodes, "tiny_psmnu", inputs, outputs, init)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    meta = {"input_height": height, "input_width": width, "max_disparity": max_disparity,
            "mean": json.dumps(MEAN), "std": json.dumps(STD), "channel_order": "RGB",
            "config": "tiny-test", "psmnu_version": "test"}
    meta.update(metadata or {})
    for k, v in meta.items():
        if v is not None:
            e = model.metadata_props.add()
            e.key, e.value = k, str(v)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path

