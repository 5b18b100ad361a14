# dmap-evaluate: score a reconstruction configuration on a synthetic dataset split.
# It is the dmap-reconstruct configuration (every stage, experiment and pipeline override applies)
# plus the keys below, which choose the samples; results.json and results.md go to output_dir.
defaults:
  - reconstruct
  - _self_

# Dataset folder written by dmap-synth (required).
data: ???
# Split: train, val, test, or all (every split).
split: test
# Categories to evaluate, e.g. [skirt,shirt]; null: all of them.
categories: null
# At most this many samples per category; 0: all.
per_category: 0
# Title of the results table; null: the overrides of the run.
title: null

hydra:
  job:
    name: evaluate  # the log file's name (evaluate.log)
