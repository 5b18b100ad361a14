# @package _global_
# The paper's own choices, so that dmap's defaults can be compared with them (docs/results.md,
# docs/benchmarks.md). The paper's text gives no step or iteration counts; these are the authors'
# released code (github.com/liren2515/DMap, scripts/step4_uv_inpainting.py and
# utils/optimization_cloth.py):
# - DISP completion from pure noise (garment_prior=disp, not dmap's skinned start), 1000 DDPM steps
#   with guidance through the network's Jacobian and a constant step size, the UV prior in torch;
#   no data consistency, no carving, the 64 grid (all off in garment_prior=disp);
# - the displacement field as a 3 x 256 MLP for 2000 Adam steps at lr 1e-3, then 200 free-vertex
#   steps at lr 1e-4.
# - the mapping network's garment depths as they come (no fusion with the normals, which dmap adds)
#   and both image models run once (no averaging with the mirrored scene, which dmap adds);
# dmap's loss terms and weights stay (docs/refinement.md says where they differ from the code's).
defaults:
  - override /garment_prior: disp

garment_prior:
  sampler:
    kind: ddpm
    num_steps: 1000
  guidance:
    mode: exact
    rho_schedule: constant

back_normal_model:
  mirror_average: false

mapping_model:
  inference:
    mirror_average: false
    normal_fusion:
      enabled: false

# The authors' code has no divergence guard; at lr 1e-3 Adam's steps on the 3 x 256 field move
# vertices by 5-9 cm in single iterations (on all 4 skirts and trousers of the first test run),
# which dmap's default guard (max_step 0.05 m) stops as a divergence. Here only a blow-up stops it.
garment_refiner:
  max_step: 0.5
  ndf:
    iterations: 2000
    lr: 0.001
    hidden: 256
    layers: 3
  vertices:
    iterations: 200
    lr: 0.0001
