"""The ONNX body estimator: its contract is checked before the model runs."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.errors import ModelFileError
from dmap.frontend.hmr import HmrNetwork


def _model(path, inputs, outputs):
    """An ONNX graph with the given inputs (name -> shape) and constant outputs (name -> array)."""
    import onnx
    from onnx import TensorProto, helper

    nodes, outs = [], []
    for name, value in outputs.items():
        value = np.asarray(value, np.float32)
        tensor = helper.make_tensor(f"{name}_value", TensorProto.FLOAT, value.shape, value.ravel().tolist())
        nodes.append(helper.make_node("Constant", [], [name], value=tensor))
        outs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, ["B", *value.shape[1:]]))
    ins = [helper.make_tensor_value_info(name, TensorProto.FLOAT, shape) for name, shape in inputs.items()]
    model = helper.make_model(helper.make_graph(nodes, "hmr", ins, outs), opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


GOOD_OUTPUTS = {"shape": np.full((1, 6), 0.5), "pose": np.zeros((1, 17, 3)), "camera": [[2.0, 0.0, 1.0]]}


@pytest.mark.parametrize("inputs, outputs, message", [
    ({"x": ["B", 3, "H", "W"]}, GOOD_OUTPUTS, "unexpected input 'x'"),
    ({"image": ["B", 1, "H", "W"]}, GOOD_OUTPUTS, r"input 'image' has shape \['B', 1, 'H', 'W'\]"),
    ({"image": ["B", 3, "H", "W"]}, {**GOOD_OUTPUTS, "pose": np.zeros((1, 24, 3))}, "output 'pose' has shape"),
    ({"image": ["B", 3, 224, 224]}, {"betas": np.zeros((1, 10)), "body_pose": np.zeros((1, 69)),
                                     "global_orient": np.zeros((1, 3))}, "outputs SMPL parameters"),
])
def test_a_model_that_breaks_the_contract_is_refused_in_one_line(tmp_path, inputs, outputs, message):
    path = _model(tmp_path / "hmr.onnx", inputs, outputs)
    with pytest.raises(ModelFileError, match=message) as err:
        HmrNetwork(path)
    assert "\n" not in str(err.value) and "hmr.onnx" in str(err.value)


def test_a_missing_model_is_refused(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        HmrNetwork(tmp_path / "none.onnx")


def test_a_model_that_meets_the_contract_gives_a_body_estimate(tmp_path, registry):
    path = _model(tmp_path / "hmr.onnx", {"image": ["B", 3, 64, 64]}, GOOD_OUTPUTS)
    estimator = registry.create("body_estimator", registry.config(
        "body_estimator", {"name": "onnx", "model_path": str(path), "resolution": "low"}))
    from dmap.types import ImageInput, RunContext

    inp = ImageInput(np.zeros((3, 128, 128), np.float32))
    body = estimator.estimate(inp, None, RunContext(inp))
    assert body.camera.extent == pytest.approx(2.0) and body.camera.center == pytest.approx((0.0, 1.0))
    assert body.params["shape"] == pytest.approx(np.full(6, 0.5)) and body.part_seg_front.shape == (128, 128)
    assert (body.part_seg_front > 0).mean() > 0.05      # a 2 m wide view centred at 1 m height sees the body
