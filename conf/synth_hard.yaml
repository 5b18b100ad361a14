# dmap-synth --config-name synth_hard: the "hard" test split, out of the training distribution
# (docs/cases.md). It is conf/synth.yaml with the sampling pushed to the edges of (and a little
# beyond) the ranges the networks were trained on (data/synth, seed 0):
# - view: |yaw| in [45, 70] degrees (training: uniform in +-45);
# - motion: walk and dance only, amplitudes x1.4 (hips, knees, arms, elbows, legs, twist; the joint
#   limits of dmap.synth.motion still apply), taken after the 40-frame blend (training: min frame 20,
#   10% A-pose and 20% turns);
# - body: muscle, weight, height and proportions each at one end of a range 0.03 wider than
#   dmap.synth.body.sample_shape's clip limits (training: a normal around 0.5 clipped there);
# - garment: the most extreme of 6 draws of the garment parameters (garment_extremeness).
# Every sample is a test sample: evaluate it with split=all.
defaults:
  - synth
  - _self_

out_dir: data/synth_hard
seed: 2020
count: 10
workers: 1
attempts: 5
min_frame: 40
view_angle_deg: 70.0
view_angle_min_deg: 45.0
motion_kinds: [walk, dance]
motion_amplitude: 1.4
shape_edges:
  muscle: [0.17, 0.88]
  weight: [0.17, 0.88]
  height: [0.22, 0.68]
  proportions: [0.17, 0.83]
garment_draws: 6
