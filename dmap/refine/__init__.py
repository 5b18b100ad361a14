"""Refinement of the reconstructed garment against the observations (paper Sec. 4.3.3).

- :mod:`dmap.refine.settings`: every setting of the garment refinement (weights, iterations,
  learning rates, the phases), importable without torch.
- :mod:`dmap.refine.losses`: the image-space losses (mask, depth, normal, pattern coordinates;
  front and mirrored back view) on projected vertices, with visibility from the ray caster, and
  the partial-UV-map term of Eq. (luv).
- :mod:`dmap.refine.field`: the neural displacement field ``Delta V = f_phi(V, V_rest)``.
- :mod:`dmap.refine.garment`: the two phases (displacement field, then free vertices) with the
  physics regulariser of ``dmap.physics``.
- :mod:`dmap.refine.measure`: before/after numbers on validation garments (``docs/refinement.md``).
"""
