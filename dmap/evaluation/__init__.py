"""Evaluation of a reconstruction configuration over a dataset, as ``dmap-evaluate`` runs it.

The parts, each a small module (``docs/evaluation.md`` describes the product):

* :mod:`dmap.evaluation.scoring`: :func:`~dmap.evaluation.scoring.score`, the one scoring function
  (CD, IoU at the sample's resolution and at a fine one, NC), and the descriptors of a sample that
  the plots put the error against (garment looseness, view angle, pose).
* :mod:`dmap.evaluation.samples`: where samples come from. A *sample source* lists the samples of a
  folder as :class:`~dmap.evaluation.samples.SampleRef` (category, index, file, a loader), without
  loading them, so a corrupt file costs one skipped sample, not the run; dmap's synthetic dataset
  is the built-in source and another format registers its own.
* :mod:`dmap.evaluation.runkey`: the run key, a digest of the composed reconstruction config and
  the sha256 of the weights it uses, stored with the results so that results of two
  configurations never mix.
* :mod:`dmap.evaluation.store`: the results folder: ``run.json`` and one JSON per sample, each
  written atomically, which is what makes a run resumable and shardable.
* :mod:`dmap.evaluation.runner`: the per-sample job (reconstruct, score, describe, record) over
  one shard of the chosen samples.
* :mod:`dmap.evaluation.report`: the merge of the per-sample records into ``samples.csv``,
  ``results.json``, the Markdown tables (median, mean, IQR, a seeded bootstrap interval of the
  median) and the plots.

``dmap.evaluate`` keeps the names the scripts import (``score``, ``choose_samples``, ...).
"""
