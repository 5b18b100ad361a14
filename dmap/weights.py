"""The verified weight-bundle container, kept under this name for code that imports it from here.

The bundle format has one home, :mod:`dmap.disp.bundle` (manifest, checksums, reader, writer);
this module re-exports its container API.
"""

from __future__ import annotations

from dmap.disp.bundle import ALLOWED_SUFFIXES, MANIFEST, Bundle, open_bundle, sha256_of, write_bundle

__all__ = ["ALLOWED_SUFFIXES", "MANIFEST", "Bundle", "open_bundle", "sha256_of", "write_bundle"]
