"""Where ISP's rest garments sit relative to the body (``ISPConfig.rest_anchor``).

The atlas ``A_Phi`` maps a pattern point to its rest position. The simulated rest garments are
settled on each sample's own rest (A-pose) body, and bodies differ in height by tens of
centimetres, so absolute rest positions cannot be told from the pattern latent alone: a shirt
fitted to a tall person's mask sits at the height of an average shirt. With
``rest_anchor="joint"`` the atlas learns positions *relative to one joint of the rest body*
(:data:`ANCHOR_JOINTS`: the pelvis root for skirts and trousers, which hang from the waist; the
base of the neck for shirts, which hang from the shoulders), and the rest garment of a new body
is placed by adding that body's joint. ``"none"`` keeps absolute positions (bundles ``disp-v1`` and
``disp-v2``).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from dmap.errors import InputError

__all__ = ["ANCHOR_JOINTS", "REST_ANCHORS", "rest_anchor_point"]

REST_ANCHORS = ("none", "joint")
ANCHOR_JOINTS = {"skirt": "root", "trousers": "root", "shirt": "neck01", "open_shirt": "neck01"}


def rest_anchor_point(params: Mapping[str, Any], category: str) -> np.ndarray:
    """The anchor joint of ``category`` on the rest (A-pose) body of anny parameters.

    Args:
        params: body parameters with ``shape`` (and optional ``resolution``), as in
            ``dmap.body.Body.params`` or a body estimate's ``params``; the pose is ignored.
        category: garment category (a key of :data:`ANCHOR_JOINTS`).

    Returns:
        ``(3,) float64`` world position of the joint in metres.

    Raises:
        InputError: no ``shape`` in ``params`` or an unknown category.
    """
    if category not in ANCHOR_JOINTS:
        raise InputError(f"no rest anchor joint for category {category!r}; known: {sorted(ANCHOR_JOINTS)}")
    if params is None or "shape" not in params:
        raise InputError("this ISP places rest garments relative to the body (rest_anchor=joint): it needs "
                         f"anny body parameters with 'shape', got {sorted(params or {})}")
    from dmap.body import BodyModel, BodyShape

    resolution = str(np.asarray(params.get("resolution", "full")))
    body = BodyModel(resolution).forward(BodyShape.from_array(np.asarray(params["shape"], np.float64)))
    return np.asarray(body.joint(ANCHOR_JOINTS[category]), np.float64)
