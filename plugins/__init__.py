"""dmap's built-in plugins (installed as the package ``dmap_plugins``).

Each module here is registered through the ``dmap`` entry-point group, exactly like a third-party
plugin. Modules stay light at import time: heavy back ends are imported inside the factories.

- ``oracle``: test doubles that read a synthetic sample's ground truth (every stage but the
  refiners). They are the upper bound of the learned pipeline and the fixtures of the tests.
- ``core``: pass-through refiners (``none``) for the no-refinement ablation.
"""
