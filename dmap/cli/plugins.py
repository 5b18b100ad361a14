"""``dmap-plugins``: list every stage, every registered component, its package and settings.

Kept light: it imports neither torch nor onnxruntime nor Hydra (plugins import those inside their
factories), so it answers in well under two seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from dmap.cli.common import run_guarded


def _format_default(value: object) -> str:
    return "???" if value == "???" else repr(value)


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    parser = argparse.ArgumentParser(prog="dmap-plugins", description=__doc__.splitlines()[0])
    parser.add_argument("--stage", help="show only this stage")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    args = parser.parse_args(argv)

    def listing() -> None:
        from dmap.registry import STAGES, default_registry

        registry = default_registry()
        stages = [args.stage] if args.stage else list(STAGES)
        if args.stage and args.stage not in STAGES:
            from dmap.errors import ConfigError

            raise ConfigError(f"unknown stage {args.stage!r}; stages: {', '.join(STAGES)}")
        if args.json:
            out = {
                stage: [
                    {
                        "name": c.name,
                        "package": c.package,
                        "description": c.description,
                        "config": {f: d if isinstance(d, (int, float, str, bool, type(None))) else repr(d)
                                   for f, _, d in c.config_fields() if f != "name"},
                    }
                    for c in registry if c.stage == stage
                ]
                for stage in stages
            }
            json.dump(out, sys.stdout, indent=2)
            print()
            return
        for stage in stages:
            print(f"{stage}:")
            components = [c for c in registry if c.stage == stage]
            if not components:
                print("  (none registered)")
            for c in components:
                print(f"  {c.name}  [{c.package}]  {c.description}")
                for field, type_name, default in c.config_fields():
                    if field == "name":
                        continue
                    print(f"      {field}: {type_name} = {_format_default(default)}")

    run_guarded(listing)


if __name__ == "__main__":
    main()
