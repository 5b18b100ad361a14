# @package _global_
# Not in the paper: DISP completion started from the ISP baseline's garment instead of pure noise.
# G_rest (from the latent fit) is skinned to the body estimate, rasterised into the panel mask M,
# moved smoothly onto U~ where U~ is observed (dmap.geometry.uvmap.blend_observations), noised to
# strength * T and denoised with the same guidance (SDEdit) plus the free-space term of
# experiment=disp_free_space; afterwards the observed cells of U^ are set to U~. G_rest is meshed on a
# 128 x 128 grid (the default 64 averages away detail that this accurate U^ has; docs/results.md).
# The Eq. (z) hinge has a margin of half a UV cell (2 / 64 / 2), so the panels reach the outer edge of
# their observed cells, and silhouette carving then refits the pattern without the fabric that U^
# puts in free space (webs between the legs and under the arms; dmap.disp.settings.CarvingConfig:
# distance). Last, the silhouette cut meshes G_rest again without the fabric that U^ still places
# more than 3 mm (half a pixel of the synthetic renders) outside the masks, at sub-cell precision
# (carving.cut).
# Free space respects occlusion by the body (free_space_occlusion, on by default): a view says nothing
# about fabric behind the body's depth there. docs/results.md measures it against the nearest fill and
# the ISP baseline, with and without occlusion, carving and the cut.
garment_prior:
  start:
    kind: skinned_rest
    strength: 0.05
  keep_observed: true
  guidance:
    silhouette_weight: 2.0
  grid_resolution: 128
  latent_fit:
    hinge_margin: 0.0156
  carving:
    distance: 0.005
    cut: 0.003
