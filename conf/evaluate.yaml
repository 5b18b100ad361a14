# dmap-evaluate: score a reconstruction configuration on a dataset (docs/evaluation.md).
# It is the dmap-reconstruct configuration (every stage, experiment and pipeline override applies)
# plus the keys below, which choose the samples, the shard and the output. Each sample's record goes
# to <output_dir>/samples/ as it is made (a rerun skips the finished ones); the run that leaves no
# chosen sample without a record writes samples.csv, results.json, results.md and plots/.
defaults:
  - reconstruct
  - _self_

# Dataset folder (required): one written by dmap-synth, or any folder in a format dmap reads.
data: ???
# Split: train, val, test, or all (every sample of the folder).
split: test
# Categories to evaluate, e.g. [skirt,shirt]; null: all of them.
categories: null
# At most this many samples per category (the first ones by index); 0: all.
per_category: 0
# This run evaluates every num_shards-th chosen sample from the shard-th one; run the shards as one
# multirun (-m shard=0,1 num_shards=2, with hydra/launcher=joblib to run them at once) or as
# separate commands into the same output_dir.
shard: 0
num_shards: 1
# Evaluate nothing; write the report from the records there are (chosen samples without one are
# listed as missing).
report_only: false
# Discard the results of another run key in output_dir instead of refusing to run (run.json says
# which key a folder holds). Do not combine it with shards that run at once.
overwrite: false
# Title of the results table; null: the reconstruction overrides of the run.
title: null

hydra:
  job:
    name: evaluate  # the log file's name (evaluate.log)
    config:
      override_dirname:
        # a multirun job's folder is named by its reconstruction overrides only, so the shards of one
        # configuration share a folder (and its default output_dir) and two configurations do not
        exclude_keys: [data, split, categories, per_category, title, output_dir, shard, num_shards, report_only,
                       overwrite]
  sweep:
    subdir: ${hydra.job.override_dirname}
