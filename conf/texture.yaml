# dmap-texture: paint a reconstructed garment on its sewing-pattern panels (docs/texture.md).
#   dmap-texture layout run=<dmap-reconstruct output folder> [out=<png>]
#   dmap-texture apply run=<folder> image=<painted png> | tile=<png> tile_cm=10 [out_dir=<folder>]
# The settings and their defaults have one home, the schema dmap.cli.texture.TextureJob (with
# canvas: dmap.apps.texture.CanvasSettings): command (layout | apply; also the first word of the
# command line), run (required), out, image, tile, tile_cm, layout, out_dir, body, pad, overwrite,
# canvas.px_per_cm, canvas.gap_cm, canvas.margin_cm, canvas.back_view (outside | as_pattern).
defaults:
  - texture_schema
  - _self_
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

# Hydra writes nothing: the outputs are the only files.
hydra:
  job:
    name: texture
    chdir: false
  output_subdir: null
  run:
    dir: .
