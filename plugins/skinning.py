"""The ISP baseline (paper Sec. 5, Table "synthetic"): a rest garment deformed by body skinning.

``isp_skinning`` is a ``garment_prior`` that ignores the partial UV map: it takes a rest garment
G_rest (settled on the A-pose body) and deforms it with linear-blend skinning of the estimated body
(``dmap.geometry.skinning``), like ISP and the other template methods the paper compares against
("rely solely on the body model's skinning function"). It isolates what DISP's image-guided UV
completion adds over skinning.

* ``rest_from: oracle``: the rest garment is the synthetic sample's ground truth
  (``sample.rest_vertices`` on the topology ``sample.garment``), so the baseline measures the
  deformation alone; it needs a synthetic sample (a synthetic-data baseline, like the oracles).
* ``rest_from: isp``: G_rest and its pattern from the ISP latent fit of M~ of a DISP bundle, exactly
  as the ``disp`` prior fits them with its default settings (``dmap.disp.fit.rest_garment``; only the
  bundle's ISP is loaded): the paper's ISP baseline, which needs no ground truth.

The garment's skinning weights come from the ``k`` nearest vertices of the A-pose body of the
estimated shape (hands and head never lend weights, nor the arms to a skirt or trousers), diffused
over the garment mesh by ``smoothing`` iterations so that a skirt blends the two legs instead of
splitting between them. The body model is the one named by the estimate's ``params["resolution"]``
(``"full"`` when absent). The skinned garment is then placed in the world by the body's frame
(``dmap.geometry.frames.body_frame``: for a synthetic sample, its view rotation).
"""

from __future__ import annotations

from dataclasses import dataclass

from dmap._settings import as_choice
from dmap.disp.settings import RestSource
from dmap.errors import ConfigError, InputError
from dmap.hookspecs import hookimpl
from dmap_plugins.assets import DEFAULT_WEIGHTS


@dataclass
class IspSkinningConfig:
    """Rest garment deformed by the estimated body's linear-blend skinning (the ISP baseline).

    Attributes:
        rest_from: where G_rest comes from: ``oracle`` (the sample's ground truth) or ``isp``
            (the ISP latent fit of the DISP bundle ``weights``, with the ``disp`` prior's defaults).
        weights: the DISP bundle of ``rest_from=isp`` (folder or asset URI).
        threads: torch CPU threads of the latent fit (0 = leave torch's setting).
        k: nearest body vertices whose weights each garment vertex averages.
        smoothing: iterations of weight diffusion along the garment mesh (0: none).
    """

    name: str = "isp_skinning"
    rest_from: RestSource = RestSource.oracle
    k: int = 8
    smoothing: int = 50
    weights: str = DEFAULT_WEIGHTS
    threads: int = 0

    def __post_init__(self) -> None:
        self.rest_from = as_choice(RestSource, self.rest_from, "garment_prior.rest_from")
        if int(self.k) < 1 or int(self.smoothing) < 0:
            raise ConfigError(f"garment_prior: k must be >= 1 and smoothing >= 0, got k={self.k}, "
                              f"smoothing={self.smoothing}")


class IspSkinningPrior:
    stage = "garment_prior"

    def __init__(self, config: IspSkinningConfig) -> None:
        self.k = int(config.k)
        self.smoothing = int(config.smoothing)
        self.isp = None
        if config.rest_from == RestSource.isp:
            from dmap._torch import set_threads
            from dmap.disp.bundle import load_isp_weights

            set_threads(config.threads)
            self.isp = load_isp_weights(config.weights, "cpu")

    def fit(self, observations, ctx):
        from dmap.geometry.skinning import skin_rest_garment
        from dmap.types import GarmentEstimate, GarmentMeshData, PosedGarment

        body, partial = observations.body, observations.partial_uv
        params = body.params
        if "shape" not in params or "pose" not in params:
            raise InputError(f"garment_prior=isp_skinning needs a body estimate with 'shape' and 'pose' "
                             f"parameters (anny), got {sorted(params)}")
        if self.isp is not None:
            from dmap.disp.fit import rest_garment

            rest = rest_garment(self.isp, partial, observations.category, body)
        else:
            from dmap.testing import true_rest_garment

            if ctx.ground_truth is None:
                raise InputError("garment_prior=isp_skinning with rest_from=oracle uses the ground-truth rest "
                                 "garment; it needs a synthetic sample")
            rest = true_rest_garment(ctx.ground_truth, partial.resolution)
        m = rest.mesh
        posed = skin_rest_garment(m, body, k=self.k, smoothing=self.smoothing)
        posed_mesh = GarmentMeshData(m.category, posed, m.panel_uv, m.panel_side, m.faces, m.vertex_of_panel)
        return GarmentEstimate(rest, PosedGarment(posed_mesh))


def _make_isp_skinning(config) -> IspSkinningPrior:
    from dmap._settings import nested

    return IspSkinningPrior(nested(IspSkinningConfig, config))


@hookimpl
def dmap_register_components(registry):
    registry.add("garment_prior", "isp_skinning", _make_isp_skinning, IspSkinningConfig,
                 "baseline (ISP): rest garment deformed by the body's linear-blend skinning")
