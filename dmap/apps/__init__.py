"""Downstream applications of a reconstruction (paper Sec. 5.4).

``dmap.apps.retarget`` moves a reconstructed garment onto a new anny pose or shape; ``dmap.apps.texture``
paints its sewing-pattern panels. Both take a ``dmap-reconstruct`` run folder and are also the
library behind ``dmap-retarget`` and ``dmap-texture``.
"""
