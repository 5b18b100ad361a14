# The best measured DISP prior (docs/results.md), the default of dmap-reconstruct: the DISP
# completion started from the ISP baseline's garment instead of pure noise (not in the paper;
# garment_prior=disp is the paper's start from noise, experiment=paper its whole schedule).
# G_rest (from the latent fit) is skinned to the body estimate, rasterised into the panel mask M,
# moved smoothly onto U~ where U~ is observed (dmap.geometry.uvmap.blend_observations), noised to
# strength * T and denoised with the same guidance (SDEdit) plus the free-space term; afterwards the
# observed cells of U^ are set to U~. G_rest is meshed on a 96 x 96 grid: the default 64 averages away
# detail that this accurate U^ has, 128 keeps more of the learned mapping's cell-to-cell noise (lower
# NC; with the ground-truth mapping 128 measured better than 64, docs/results.md). The Eq. (z) hinge
# has a margin of half a UV cell (2 / 64 / 2), so the panels reach the outer edge of their observed
# cells, and silhouette carving then refits the pattern without the fabric that U^ puts in free
# space (webs between the legs and under the arms; dmap.disp.settings.CarvingConfig: distance). Last, the silhouette cut meshes G_rest
# again without the fabric that U^ still places more than 3 mm (half a pixel of the synthetic renders)
# outside the masks, at sub-cell precision (carving.cut). Free space respects occlusion by the body
# (free_space_occlusion, on by default). The UV prior runs in onnxruntime (its ONNX form exported
# from the bundle on first use: as accurate as torch and not slower, docs/benchmarks.md); the ISP's
# latent fit needs gradients and stays in torch.
defaults:
  - disp
  - _self_

start:
  kind: skinned_rest
  strength: 0.05
keep_observed: true
guidance:
  silhouette_weight: 2.0
grid_resolution: 96
latent_fit:
  hinge_margin: 0.0156
carving:
  distance: 0.005
  cut: 0.003
denoiser: onnx
