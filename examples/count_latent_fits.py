"""How many ISP latent fits the DISP prior runs on one input (the first fit and the carving refits).

Run::

    python examples/count_latent_fits.py [reconstruction overrides, e.g. input=... experiment=no_refine]

Wraps ``dmap.isp.fit.fit_latent_to_mask`` and ``dmap.disp.fit.rest_from_fit``, runs the main command
(``dmap-reconstruct``, writing into a temporary folder unless ``output_dir=`` is given) and prints each
call in order with its seconds and, for a carving refit, its ``outside_weight``: a refit followed by
no rest mesh was rejected (``dmap.disp.fit.carve``).
"""

from __future__ import annotations

import sys
import tempfile
import time
from typing import Any, Callable

CALLS: list[tuple] = []


def _timed(name: str, fn: Callable) -> Callable:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        CALLS.append((name, round(time.perf_counter() - start, 2), kwargs.get("outside_weight")))
        return out
    return wrapper


def main(argv: list[str]) -> None:
    import dmap.disp.fit as disp_fit
    import dmap.isp.fit as isp_fit
    from dmap.cli.reconstruct import main as reconstruct

    isp_fit.fit_latent_to_mask = _timed("latent fit", isp_fit.fit_latent_to_mask)
    disp_fit.rest_from_fit = _timed("rest mesh", disp_fit.rest_from_fit)
    with tempfile.TemporaryDirectory() as tmp:
        extra = [] if any(a.startswith("output_dir=") for a in argv) else [f"output_dir={tmp}/out"]
        reconstruct([*argv, *extra, f"hydra.run.dir={tmp}/run"])
    for name, seconds, weight in CALLS:
        print(f"{name}: {seconds:.2f} s" + (f" (outside_weight {weight})" if weight is not None else ""))
    print(f"{sum(n == 'latent fit' for n, _, _ in CALLS)} latent fits")


if __name__ == "__main__":
    main(sys.argv[1:])
