# dmap-retarget: a dmap-reconstruct run folder onto new anny poses and shapes (docs/retargeting.md).
# Every key and its meaning: dmap.cli.retarget.RetargetJob, whose settings (method, skinning.*,
# relax.*, simulate.*, threads) are dmap.apps.retarget.RetargetSettings; a typo or a wrongly typed
# value fails when the config is composed.
defaults:
  - retarget_schema
  - paths: default
  - _self_

# The output folder of a dmap-reconstruct run (required).
run: ???
# Where the retargeted garment goes. Defaults to Hydra's run directory; give output_dir=... to choose.
output_dir: ${paths.output_dir}
# Overwrite an existing, non-empty output directory.
overwrite: false

# The target body. Nothing given retargets onto the run's own body.
# pose: a JSON file {"bone": [x, y, z], ...} of rotation vectors (radians, world axes) of the bones of
# dmap.body.POSE_BONES; bones: the same on the command line, bones={upperleg01.L:[-0.4,0,0]}. The
# bones left out keep the run's rotation.
pose: null
bones: null
# shape.<gender|age|muscle|weight|height|proportions>=<0..1>; null keeps the run's value.
# motion.kind=walk|turn|dance|a_pose gives one garment per frame: motion.frames=[...] or
# motion.start/stop/step (see dmap.cli.retarget.MotionChoice).

# relax (skinning, then the physics relaxation), simulate (skinning, then a short cloth
# simulation) or skin (skinning alone).
method: relax

hydra:
  job:
    name: retarget  # the log file's name (retarget.log)
    chdir: false
  output_subdir: null
