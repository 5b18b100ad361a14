"""The photo plugins (torch and ONNX), their contracts, wrong models, and the keypoint function."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dmap.errors import InputError, ModelFileError
from dmap.types import CATEGORIES, ImageInput, NormalMaps, Segmentation

from .conftest import FIXTURE, SIZE


def _one_line(excinfo) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg
    return msg


@pytest.fixture(scope="module")
def photo():
    from dmap.synth.dataset import RenderSettings, load_sample

    s = load_sample(FIXTURE / "trousers" / "000000.npz", RenderSettings(resolution=SIZE))
    return s.renders["rgb"], s.renders["garment_mask_front"]


def _registry():
    from dmap.registry import build_registry

    return build_registry()


def test_the_four_components_are_registered_and_build_from_a_network_folder(tiny_net_folder, photo):
    from dmap.interfaces import NormalEstimator, Segmenter

    reg = _registry()
    assert {"photo_net", "onnx"} <= set(reg.names("segmenter")) and {"photo_net", "onnx"} <= set(reg.names("normal_estimator"))
    image, mask = photo
    inp = ImageInput(image=image, category="trousers")
    for name in ("photo_net", "onnx"):
        seg_cls = reg.get("segmenter", name).config_class
        seg = reg.create("segmenter", seg_cls(weights=str(tiny_net_folder)))
        assert isinstance(seg, Segmenter)
        norm_cls = reg.get("normal_estimator", name).config_class
        est = reg.create("normal_estimator", norm_cls(weights=str(tiny_net_folder)))
        assert isinstance(est, NormalEstimator)
        given = Segmentation(mask, "trousers")
        n = est.estimate(inp, given, None)
        assert isinstance(n, NormalMaps) and np.array_equal(n.front_mask, mask)
        assert np.allclose(np.linalg.norm(n.front[:, mask], axis=0), 1, atol=1e-4) and not n.front[:, ~mask].any()
        try:
            s = seg.segment(inp, None)
        except InputError as exc:  # an untrained network may find no garment: one clear line
            assert "found no garment" in str(exc) and "\n" not in str(exc)
            continue
        assert s.category == "trousers" and s.garment_mask.shape == mask.shape


def test_the_onnx_export_of_the_network_matches_torch_and_meets_both_contracts(tiny_net_folder, photo, tmp_path):
    from dmap.photo.contracts import NormalEncoding, OnnxNormalModel, OnnxSegmenterModel
    from dmap.photo.export import export_photo_net, photo_parity
    from dmap.photo.network import load_photo_net
    from dmap.photo.predict import PhotoPredictor, predict_framed

    net = load_photo_net(tiny_net_folder)
    path = export_photo_net(net, tmp_path / "photo.onnx", SIZE)
    assert photo_parity(net, path, SIZE) < 1e-4
    image, mask = photo
    seg = OnnxSegmenterModel(path)
    assert seg.classes == ("background", "body", "garment") and seg.has_category and seg.size == (SIZE, SIZE)
    masks, cat = seg.garment_scores(image)
    ref = predict_framed(PhotoPredictor(net), image, (0.0, 0.0, float(SIZE), float(SIZE)))
    assert masks.shape == (4, SIZE, SIZE) and np.allclose(cat, ref.category_probs, atol=1e-4)
    assert np.allclose(masks[int(np.argmax(cat))], ref.garment_prob, atol=1e-4)
    n = OnnxNormalModel(path, NormalEncoding()).normals(image)
    assert np.allclose(n[:, ref.person_mask], ref.normals[:, ref.person_mask], atol=1e-3)


def test_normal_encodings_convert_to_the_camera_frame():
    from dmap.photo.contracts import ChannelOrder, NormalEncoding, NormalFrame, NormalRange

    true = np.array([0.3, 0.5, 0.81])[:, None, None] * np.ones((3, 2, 2))
    true /= np.linalg.norm(true, axis=0)
    cv = true * np.array([1, -1, -1])[:, None, None]  # OpenCV axes: y down, z away from the camera
    unsigned_bgr = ((cv + 1) / 2)[::-1]
    enc = NormalEncoding(NormalFrame.opencv, NormalRange.unsigned, ChannelOrder.zyx)
    assert np.allclose(enc.decode(unsigned_bgr), true, atol=1e-6)
    assert np.allclose(NormalEncoding().decode(true * 7), true, atol=1e-6)


def _export(module, path, inputs, outputs, props=None):
    from dmap.export.image import write_onnx

    return write_onnx(module.eval(), inputs, path, tuple(outputs), props or {})


class _Fn(torch.nn.Module):
    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, *x):
        return self.fn(*x)


@pytest.mark.parametrize("case, match", [
    ("input_name", "unexpected input 'x'; the contract's inputs are image"),
    ("input_dtype", "input 'image' is float16, the contract needs float32"),
    ("channels", "input 'image' has shape ['B', 1, 64, 64], the contract needs ['B', 3, 'H', 'W']"),
    ("no_output", "no output named 'labels' (class-label map) or 'masks' (per-garment masks); it has seg"),
    ("mask_count", "output 'masks' has shape ['B', 3, 64, 64], the contract needs ['B', 4, 'H', 'W']"),
    ("class_count", "output 'labels' has 5 classes but 3 class names are given"),
    ("no_garment_class", "no class names a garment"),
    ("no_class_names", "the class names of output 'labels' are unknown"),
])
def test_a_wrong_segmenter_is_refused_naming_the_mismatch(tmp_path, case, match):
    from dmap.photo.contracts import OnnxSegmenterModel

    image = {"image": torch.zeros(1, 3, SIZE, SIZE)}
    labels = lambda x: x[:, :1].repeat(1, 3, 1, 1)  # noqa: E731
    props = {"dmap.labels": json.dumps(["background", "body", "skirt"])}
    outputs, fn, classes = ["labels"], labels, ()
    if case == "input_name":
        image = {"x": torch.zeros(1, 3, SIZE, SIZE)}
    elif case == "input_dtype":
        image = {"image": torch.zeros(1, 3, SIZE, SIZE, dtype=torch.float16)}
        fn = lambda x: x[:, :1].repeat(1, 3, 1, 1).float()  # noqa: E731
    elif case == "channels":
        image = {"image": torch.zeros(1, 1, SIZE, SIZE)}
    elif case == "no_output":
        outputs = ["seg"]
    elif case == "mask_count":
        outputs, fn = ["masks"], labels
    elif case == "class_count":
        fn = lambda x: x[:, :1].repeat(1, 5, 1, 1)  # noqa: E731
    elif case == "no_garment_class":
        classes = ("background", "hair", "face")
    elif case == "no_class_names":
        props = {}
    path = _export(_Fn(fn), tmp_path / f"{case}.onnx", image, outputs, props)
    with pytest.raises(ModelFileError) as e:
        OnnxSegmenterModel(path, classes=classes)
    msg = _one_line(e)
    assert match in msg and str(path) in msg


def test_a_wrong_normal_model_and_missing_files_are_refused(tmp_path):
    from dmap.photo.contracts import NormalEncoding, OnnxNormalModel

    path = _export(_Fn(lambda x: x[:, :2]), tmp_path / "n2.onnx", {"image": torch.zeros(1, 3, SIZE, SIZE)}, ["normals"])
    with pytest.raises(ModelFileError) as e:
        OnnxNormalModel(path, NormalEncoding())
    assert "output 'normals' has shape ['B', 2, 64, 64], the contract needs ['B', 3, 'H', 'W']" in _one_line(e)
    with pytest.raises(ModelFileError, match="does not exist"):
        OnnxNormalModel(tmp_path / "none.onnx", NormalEncoding())
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="cannot be loaded"):
        OnnxNormalModel(junk, NormalEncoding())


def test_a_per_garment_mask_model_segments_the_requested_category(tmp_path, photo):
    from dmap.photo.contracts import OnnxSegmenterModel
    from dmap.photo.stages import segment_with_onnx

    image, mask = photo

    def masks(x):  # test double: 'skirt' is the bright pixels, the other categories nothing
        bright = (x.mean(dim=1, keepdim=True) > 0.5).float()
        return torch.cat([bright, torch.zeros_like(bright).repeat(1, 3, 1, 1)], 1)

    path = _export(_Fn(masks), tmp_path / "masks.onnx", {"image": torch.zeros(1, 3, SIZE, SIZE)}, ["masks"])
    model = OnnxSegmenterModel(path)
    seg = segment_with_onnx(model, ImageInput(image=image))
    assert seg.category == "skirt"
    assert np.array_equal(seg.garment_mask, image.mean(axis=0) > 0.5)
    with pytest.raises(InputError) as e:
        segment_with_onnx(model, ImageInput(image=image, category="shirt"))
    assert "found no garment" in _one_line(e)


class _FixedKeypoints:
    """Test double of a PhotoPredictor: the same keypoints (network pixels) whatever it is shown."""

    image_size = SIZE
    keypoint_names = tuple(f"kp{i}" for i in range(23))

    def predict_batch(self, images):
        from dmap.photo.predict import PhotoOutputs

        B = len(images)
        kp = np.zeros((B, 23, 3), np.float32)
        kp[:, :, 0], kp[:, :, 1], kp[:, :, 2] = np.arange(23) * 2.5, 60 - np.arange(23) * 2, 0.9
        probs = np.zeros((B, 3, SIZE, SIZE), np.float32)
        probs[:, 2, 16:48, 20:40] = 1
        probs[:, 0] = 1 - probs[:, 2]
        return PhotoOutputs(probs, np.ones((B, 3, SIZE, SIZE), np.float32) / np.sqrt(3), kp,
                            np.full((B, 4), 0.25, np.float32))


def test_estimate_keypoints_returns_rows_in_the_images_pixels(tiny_net_folder, photo, monkeypatch):
    from dmap.photo import keypoints as K
    from dmap.photo.predict import garment_box

    image, mask = photo
    kp = K.estimate_keypoints(image, mask, weights=str(tiny_net_folder))  # the real (untrained) network
    assert kp.shape == (23, 3) and kp.dtype == np.float32 and ((0 <= kp[:, 2]) & (kp[:, 2] <= 1)).all()
    assert (K.estimate_keypoints(image, mask, weights=str(tiny_net_folder), min_confidence=1.01)[:, 2] == 0).all()
    monkeypatch.setattr(K, "_predictor", lambda weights, threads: _FixedKeypoints())
    kp = K.estimate_keypoints(image, mask)
    x0, y0, side, _ = garment_box(mask)
    scale = side / SIZE  # network pixels -> image pixels (both with centres at j + 0.5)
    assert np.allclose(kp[:, 0], x0 + np.arange(23) * 2.5 * scale, atol=1e-4)
    assert np.allclose(kp[:, 1], y0 + (60 - np.arange(23) * 2) * scale, atol=1e-4)
    big = np.ascontiguousarray(np.repeat(np.repeat(image, 2, axis=1), 2, axis=2))
    kp2 = K.estimate_keypoints(big, np.repeat(np.repeat(mask, 2, 0), 2, 1))
    assert np.allclose(kp2[:, :2], 2 * kp[:, :2], atol=1e-3)
    p = K.estimate_person(big)  # no mask: found on the whole image, then framed (two passes)
    assert p.person_mask.shape == big.shape[1:] and p.garment_mask.any() and p.keypoints.shape == (23, 3)
    with pytest.raises(InputError) as e:
        K.estimate_keypoints(image[0])
    assert "(3, H, W) float RGB" in _one_line(e)
    with pytest.raises(InputError) as e:
        K.estimate_keypoints(image, np.zeros_like(mask))
    assert "mask is empty" in _one_line(e)
    monkeypatch.undo()
    with pytest.raises(ModelFileError) as e:
        K.estimate_keypoints(image, weights="/nonexistent/photo_net")
    assert "train it with dmap-train task=photo" in _one_line(e)


def test_the_predictor_runs_the_network_once_per_distinct_input(tiny_net_folder):
    from dmap.photo.predict import RECENT_RESULTS, PhotoPredictor

    p = PhotoPredictor(str(tiny_net_folder))
    calls = []
    p.net.register_forward_hook(lambda *_: calls.append(1))
    x = np.random.default_rng(0).random((1, 3, SIZE, SIZE), dtype=np.float32)
    a, b = p.predict_batch(x), p.predict_batch(x.copy())
    assert len(calls) == 1 and np.array_equal(a.keypoints, b.keypoints)
    for k in range(RECENT_RESULTS + 1):
        p.predict_batch(x + k + 1e-3)
    p.predict_batch(x)
    assert len(calls) == RECENT_RESULTS + 3  # the first input was forgotten, so it ran again
