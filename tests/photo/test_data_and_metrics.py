"""The photo view cache, its randomisation, the losses and heatmap decoding, and the metrics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dmap.types import CATEGORIES

from .conftest import FIXTURE, SIZE


def test_the_cache_holds_the_samples_own_render_as_its_first_view(photo_cache):
    from dmap.photo.data import PhotoDataset
    from dmap.synth.dataset import RenderSettings, load_sample

    ds = PhotoDataset(photo_cache, first_view_only=True)
    assert len(ds) == 4 and len(ds.keypoint_names) == 23 and ds.keypoint_names[5] == "left_shoulder"
    i = ds.names.index("skirt/000000#0")
    sample = load_sample(FIXTURE / "skirt" / "000000.npz", RenderSettings(resolution=SIZE))
    r = sample.renders
    item = ds[i]
    assert np.abs(item["image"] - r["rgb"]).max() <= 1 / 255 + 1e-6
    assert np.array_equal(item["labels"] == 2, r["garment_mask_front"])
    assert np.array_equal(item["labels"] > 0, r["garment_mask_front"] | (r["body_parts_front"] > 0))
    assert np.allclose(item["keypoints"], r["keypoints2d"])
    on = r["garment_mask_front"]
    assert np.abs(item["normals"][:, on] - r["normals_front"][:, on]).max() < 0.02
    assert item["category"] == CATEGORIES.index("skirt")
    # the second view is another yaw with another appearance
    full = PhotoDataset(photo_cache)
    a, b = full[full.names.index("skirt/000000#0")], full[full.names.index("skirt/000000#1")]
    assert not np.array_equal(a["labels"], b["labels"]) and np.abs(a["image"] - b["image"]).mean() > 0.02


def test_the_flip_mirrors_labels_normals_and_swaps_left_and_right(photo_cache):
    from dmap.photo.data import AppearanceAugmentation, PhotoDataset, augment_view

    ds = PhotoDataset(photo_cache, first_view_only=True)
    a = ds.arrays
    i = ds.names.index("shirt/000000#0")
    off = AppearanceAugmentation(background=0, recolour=0, pattern=0, skin=0, lighting=0, colour=0, scale=0,
                                 shift_px=0, flip=1.0, blur=0, noise=0, jpeg=0, grayscale=0)
    normals = a["normals"][i].astype(np.float32) / 127
    img, lab, n, kp = augment_view(np.random.default_rng(0), a["rgb"][i], a["labels"][i], normals,
                                   a["keypoints"][i], off, ds.flip_perm)
    assert np.array_equal(lab, a["labels"][i][:, ::-1])
    assert np.allclose(img, a["rgb"][i][:, :, ::-1] / 255.0, atol=1e-6)
    assert np.allclose(n[0], -normals[0][:, ::-1]) and np.allclose(n[1:], normals[1:, :, ::-1])
    left, right = ds.keypoint_names.index("left_wrist"), ds.keypoint_names.index("right_wrist")
    src = a["keypoints"][i]
    assert kp[left, 0] == pytest.approx(SIZE - src[right, 0], abs=1e-4)  # pixel j spans [j, j + 1)
    assert kp[left, 1] == pytest.approx(src[right, 1], abs=1e-4)


def test_randomised_items_differ_per_read_and_keep_keypoints_on_their_pixels(photo_cache):
    from dmap.photo.data import AppearanceAugmentation, PhotoDataset

    ds = PhotoDataset(photo_cache, augmentation=AppearanceAugmentation(flip=0.0), seed=3)
    x, y = ds[0], ds[0]
    assert x["image"].shape == (3, SIZE, SIZE) and x["image"].dtype == np.float32
    assert 0 <= x["image"].min() and x["image"].max() <= 1
    assert np.abs(x["image"] - y["image"]).mean() > 1e-3
    # shifted and zoomed keypoints still land where the (equally moved) body is
    for it in (x, y):
        inside = it["keypoints"][:, 2] > 0
        cols, rows = np.round(it["keypoints"][inside, :2]).astype(int).T
        near = [it["labels"][max(r - 2, 0):r + 3, max(c - 2, 0):c + 3].max() > 0 for c, r in zip(cols, rows)]
        assert np.mean(near) > 0.8
        person = it["labels"] > 0
        assert np.allclose(np.linalg.norm(it["normals"], axis=0)[person], 1, atol=1e-3)
        assert not it["normals"][:, ~person].any()


def test_heatmap_targets_decode_to_their_keypoints_and_perfect_outputs_cost_nothing():
    from dmap.photo.losses import LossWeights, decode_heatmaps, gaussian_targets, photo_losses

    kp = torch.tensor([[[10.0, 20.0, 1.0], [33.3, 47.6, 1.0], [-5.0, 3.0, 0.0]]])
    target = gaussian_targets(kp, (32, 32), 2.0, 1.5)
    dec = decode_heatmaps(torch.log(target + 1e-12), (64, 64))
    assert torch.allclose(dec[0, :2, :2], kp[0, :2, :2], atol=0.15)
    labels = torch.zeros(1, 64, 64, dtype=torch.long)
    labels[:, 10:40, 10:40] = 2
    normals = torch.zeros(1, 3, 64, 64)
    normals[:, 2] = 1
    out = {"labels": torch.nn.functional.one_hot(labels, 3).permute(0, 3, 1, 2).float() * 50,
           "category": torch.tensor([[50.0, 0, 0, 0]]), "normals": normals * 3,
           "heatmaps": torch.log(target + 1e-12), "in_image": torch.tensor([[30.0, 30.0, -30.0]])}
    batch = {"labels": labels, "category": torch.tensor([0]), "normals": normals, "keypoints": kp}
    terms = photo_losses(out, batch, LossWeights())
    entropy = -(target * torch.log(target + 1e-12)).sum(dim=(-2, -1))[0, :2].mean()
    assert terms["labels"] < 1e-6 and terms["category"] < 1e-6 and terms["normals"] < 1e-6
    assert terms["heatmaps"] == pytest.approx(float(entropy), abs=1e-3)  # the CE floor
    batch["normals"] = -normals
    assert photo_losses(out, batch, LossWeights())["normals"] == pytest.approx(2.0)


class _TruthPredictor:
    """Test double: returns the items' own ground truth (optionally with every category wrong)."""

    def __init__(self, ds, wrong_category=False):
        self.ds, self.wrong = ds, wrong_category

    def predict_batch(self, images):
        from dmap.photo.predict import PhotoOutputs

        items = [it for it in (self.ds[i] for i in range(len(self.ds)))
                 if any(np.array_equal(it["image"], im) for im in images)]
        probs = np.stack([np.eye(3, dtype=np.float32)[it["labels"]].transpose(2, 0, 1) for it in items])
        cats = np.stack([np.eye(4, dtype=np.float32)[(it["category"] + self.wrong) % 4] for it in items])
        return PhotoOutputs(probs, np.stack([it["normals"] for it in items]),
                            np.stack([it["keypoints"] for it in items]), cats)


def test_evaluate_scores_the_truth_perfectly_and_a_wrong_category_as_zero(photo_cache):
    from dmap.photo.data import PhotoDataset
    from dmap.photo.evaluate import evaluate, format_table

    ds = PhotoDataset(photo_cache, first_view_only=True)
    res = evaluate(_TruthPredictor(ds), ds, batch_size=3)
    m = res["all"]
    assert m["images"] == 4 and m["garment_iou"] == 1.0 and m["category_acc"] == 1.0
    assert m["normal_median_deg"] < 0.5 and m["kp_error_px"] == 0.0 and m["pck"] == 1.0
    assert set(res["per_category"]) == set(CATEGORIES) and res["pck_px"] == pytest.approx(0.05 * SIZE)
    assert evaluate(_TruthPredictor(ds, wrong_category=True), ds)["all"]["category_acc"] == 0.0
    table = format_table(res)
    assert table.count("\n") == 6 and "| all | 4 | 1.000 | 1.000 |" in table
