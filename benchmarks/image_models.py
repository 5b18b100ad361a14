"""Latency of the image models, torch against onnxruntime, at the default resolution and steps.

Run ``python benchmarks/image_models.py [--repeats 5] [--threads 2]``. Times, per model, one
regression pass (the shipped networks), the pipeline's default of two regression passes averaged
(the scene and its mirror, ``mirror_average``, onnxruntime), and a diffusion model of the same size sampled with the
default DDIM step count (untrained weights: latency only), in torch and in onnxruntime on the same
inputs, and prints the largest torch/onnxruntime difference on the shipped example's conditions.
Record results in ``docs/benchmarks.md`` with the machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from dmap.export.bundle import SHIPPED


def _time(fn, repeats: int) -> float:
    fn()  # warm-up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--bundle", default=SHIPPED["image_models"])
    args = p.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(args.threads)
    from dmap.diffusion.denoiser import TorchDenoiser
    from dmap.diffusion.unet import DenoiserModel
    from dmap.export.image import export_image_network
    from dmap.mapping import conditions as C
    from dmap.mapping.checkpoint import load_image_network, resolve_weights
    from dmap.mapping.onnx_network import OnnxImageNetwork
    from dmap.mapping.predict import run_mirror_averaged, run_network
    from dmap.mapping.settings import SamplingSettings

    rows = {}
    tmp = Path(tempfile.mkdtemp())
    rng = np.random.default_rng(0)
    for sub, stage, cc, oc in (("back_normals", "back_normal_model", C.BACK_NORMAL_COND_CHANNELS, C.BACK_NORMAL_TARGET_CHANNELS),
                               ("mapping", "mapping_model", C.MAPPING_COND_CHANNELS, C.MAPPING_TARGET_CHANNELS)):
        folder = resolve_weights(f"{args.bundle}/{sub}")
        torch_net = load_image_network(str(folder), stage, cc, oc)
        onnx_path = export_image_network(torch_net.model, tmp / f"{sub}.onnx", stage)
        onnx_net = OnnxImageNetwork(onnx_path, stage, cc, oc, threads=args.threads)
        cond = rng.normal(0, 0.5, (cc, 128, 128)).astype(np.float32)
        a = run_network(torch_net, cond, "skirt")
        b = run_network(onnx_net, cond, "skirt")
        row = {"regression_torch_s": _time(lambda: run_network(torch_net, cond, "skirt"), args.repeats),
               "regression_onnx_s": _time(lambda: run_network(onnx_net, cond, "skirt"), args.repeats),
               "max_abs_diff": float(np.abs(a - b).max())}
        row["mirror_averaged_onnx_s"] = _time(lambda: run_mirror_averaged(onnx_net, cond, "skirt", *C.LAYOUTS[sub]),
                                              args.repeats)
        cfg = torch_net.model.config
        from dataclasses import replace

        diff_model = DenoiserModel(replace(cfg, in_channels=oc)).eval()
        diff_onnx = OnnxImageNetwork(export_image_network(diff_model, tmp / f"{sub}_diff.onnx", stage), stage, cc, oc,
                                     threads=args.threads)
        steps = SamplingSettings()
        row["diffusion_steps"] = steps.num_steps
        row["diffusion_torch_s"] = _time(lambda: run_network(TorchDenoiser(diff_model), cond, "skirt", steps), 1)
        row["diffusion_onnx_s"] = _time(lambda: run_network(diff_onnx, cond, "skirt", steps), 1)
        rows[sub] = row
        print(sub, json.dumps(row), flush=True)
    total = {k: rows["back_normals"][k] + rows["mapping"][k] for k in
             ("regression_torch_s", "regression_onnx_s", "mirror_averaged_onnx_s", "diffusion_torch_s",
              "diffusion_onnx_s")}
    print("both models per image:", json.dumps(total))


if __name__ == "__main__":
    main()
