"""Latency of the DISP networks, torch against onnxruntime, with the shipped bundle.

Run ``python benchmarks/disp_onnx.py [--repeats 5] [--threads 1]``. Times, in torch and in
onnxruntime on the same inputs: one call of the UV prior's UNet; a whole guided completion
(``dmap.disp.completion.complete_uv_map``) at the default sampler settings with the Jacobian-free
guidance, on a fixture sample's UV map with its left half observed (same noise in both runtimes);
and the ISP pattern net on the nodes of the default 64^2 meshing grid and the atlas on as many
points. Prints each time and the largest torch/onnxruntime difference. Record results in
``docs/benchmarks.md`` with the machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def _time(torch_fn, onnx_fn, repeats: int) -> dict[str, float]:
    """Median seconds of each function, after a warm-up call of each; the calls alternate, so the
    two runtimes see the same load on a shared machine. No autograd."""
    import torch

    times: dict[str, list[float]] = {"torch_s": [], "onnxruntime_s": []}
    with torch.no_grad():
        torch_fn(), onnx_fn()
        for _ in range(repeats):
            for key, fn in (("torch_s", torch_fn), ("onnxruntime_s", onnx_fn)):
                t0 = time.perf_counter()
                fn()
                times[key].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--bundle", default="builtin://weights/disp-v4")
    args = p.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(args.threads)
    from dmap.diffusion.denoiser import TorchDenoiser
    from dmap.disp.bundle import load_disp_weights
    from dmap.disp.completion import complete_uv_map
    from dmap.disp.settings import DISPSettings
    from dmap.export.disp import export_isp, export_uv_prior, isp_atlas_contract, isp_pattern_contract, load_uv_prior
    from dmap.isp.sdf import grid_nodes
    from dmap.onnx import load_session, run_session
    from dmap.synth.dataset import load_sample

    w = load_disp_weights(args.bundle, "cpu")
    r = w.resolution
    tmp = Path(tempfile.mkdtemp())
    torch_net = TorchDenoiser(w.prior)
    categorical = w.prior.config.num_class_embeds is not None
    onnx_net = load_uv_prior(export_uv_prior(w.prior, tmp / "uv_prior.onnx", r), r, categorical, args.threads)
    rows: dict = {"bundle": str(w.root.name), "resolution": r, "threads": args.threads}

    gen = torch.Generator().manual_seed(0)
    x = torch.randn(1, 4, r, 2 * r, generator=gen)
    t, cat = torch.tensor([500]), torch.tensor([0]) if categorical else None
    with torch.no_grad():
        ref = torch_net(x, t, None, cat)
    rows["unet_call"] = {**_time(lambda: torch_net(x, t, None, cat), lambda: onnx_net(x, t, None, cat), args.repeats),
                         "max_abs_difference": float((onnx_net(x, t, None, cat) - ref).abs().max())}

    sample = load_sample(Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "synth" / "skirt" / "000000.npz")
    uv, mask = sample.uv_map(r)
    seen = mask.copy()
    seen[:, :, r // 2:] = False
    partial = np.where(seen[:, None], uv, -1.0).astype(np.float32)
    settings = DISPSettings()
    runs = {}

    def completion(net, name):
        runs[name] = complete_uv_map(net, partial, seen, mask, "skirt", w.normaliser, settings, schedule=w.schedule)

    rows["completion"] = {"steps": settings.sampler.num_steps, "sampler": settings.sampler.kind.value,
                          "guidance": settings.guidance.mode.value,
                          **_time(lambda: completion(torch_net, "torch"), lambda: completion(onnx_net, "onnx"),
                                  max(1, args.repeats // 2))}
    rows["completion"]["max_abs_difference_m"] = float((runs["torch"][0] - runs["onnx"][0]).abs().max())
    rows["completion"]["same_mask"] = bool(torch.equal(runs["torch"][1], runs["onnx"][1]))

    isp, _ = w.isp.model("skirt")
    files = export_isp(isp, tmp)
    cfg = isp.config
    emb = cfg.conditioning == "embedding"
    nodes = torch.as_tensor(grid_nodes(64).reshape(-1, 2), dtype=torch.float32)
    z = isp.latents.weight.mean(0).detach()
    side = torch.where(nodes[:, 0] < 0, -1.0, 1.0)
    cat_in = {"category": np.zeros(1, np.int64)} if emb else {}
    for part, contract, feeds, fn in (
            ("isp_pattern", isp_pattern_contract(cfg.latent_dim, cfg.num_labels, emb),
             {"uv": nodes.numpy(), "z": z.numpy(), **cat_in}, lambda: isp.pattern(nodes, z, "skirt" if emb else None)),
            ("isp_atlas", isp_atlas_contract(cfg.latent_dim, emb),
             {"uv": nodes.numpy(), "side": side.numpy(), "z": z.numpy(), **cat_in},
             lambda: isp.atlas(nodes, side, z, "skirt" if emb else None))):
        session = load_session(files[part.split("_")[1]], contract, args.threads)
        rows[part] = {"points": len(nodes),
                      **_time(fn, lambda: run_session(session, contract, feeds), args.repeats)}
    print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
