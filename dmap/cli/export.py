"""``dmap-export``: every network of a weight bundle to ONNX, with a parity check against torch.

Usage::

    dmap-export                                          # every shipped network, into its bundle
    dmap-export image_models=runs/my-bundle out_dir=out/onnx tolerance=1e-4
    dmap-export disp=builtin://weights/disp-v4 out_dir=out/onnx   # the UV prior and the ISP MLPs

Given no bundle it exports both shipped ones (the image models and the DISP bundle); given one,
only that one. Writes ``<name>.onnx`` per network and ``export.json`` (stage, parity, sha256 per
file). A
configuration error is one line with exit code 2, a missing or damaged model file one line with exit
code 1; a network whose ONNX output differs from torch by more than ``tolerance`` is not kept.
See ``docs/onnx.md``.
"""

from __future__ import annotations

import sys
from typing import Sequence

from dmap.cli.common import run_guarded


def _settings(argv: Sequence[str]):
    from omegaconf import OmegaConf

    from dmap.cli.config import one_line_config_error
    from dmap.errors import ConfigError
    from dmap.export.bundle import ExportSettings

    try:
        schema = OmegaConf.structured(ExportSettings)
        bad = [a for a in argv if "=" not in a]
        if bad:
            raise ConfigError(f"cannot read {bad[0]!r}: give settings as key=value (e.g. out_dir=out/onnx)")
        merged = OmegaConf.merge(schema, OmegaConf.from_dotlist(list(argv)))
        return OmegaConf.to_object(merged)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(one_line_config_error(exc)) from None


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)

    def run() -> None:
        from dmap.export.bundle import export

        export(_settings(argv))

    run_guarded(run)


if __name__ == "__main__":
    main()
