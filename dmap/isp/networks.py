"""The Implicit Sewing Pattern model (ISP, Li et al. 2023; DMap Sec. 3.1).

ISP is an auto-decoder: every training garment owns a latent code ``z`` and two MLPs decode it.

* ``pattern_net`` is ``I_Theta`` of Eq. (pattern): ``(u, z) -> (s, l)`` for **both** panels at once.
  Design choice: one shared trunk with two heads (front, back), i.e. the output is
  ``(s_front, s_back, logits_front[L], logits_back[L])``. Front and back share their side seams at the
  same ``u`` (conventions.md), so a shared trunk reads one garment shape from ``z``, and the latent fit
  of Eq. (z) gets both panels from one pass over the UV grid.
* ``atlas_net`` is ``A_Phi`` of Eq. (uv): ``(u, side, z) -> X``, the 3D rest position of the garment
  point at ``u`` on panel ``side`` (+1 front, -1 back). It predicts *normalised* positions; metres are
  ``X = position_mean[c] + position_scale[c] * atlas_net(...)`` with per-category statistics stored in
  the model (and its safetensors file). The same normalisation is used for the DISP UV maps.
  With ``ISPConfig.rest_anchor == "joint"`` the positions are relative to an anchor joint of the
  garment's rest body (``dmap.isp.anchor``): add the body's joint to place the garment.

UV inputs go through axis-aligned Fourier features ``(u, v, sin(2^k pi u), cos(2^k pi u), ...)`` so the
SDF can keep sharp panel corners.

Category conditioning is a config choice (:attr:`ISPConfig.conditioning`): ``"per_category"`` (the
default; one model per garment category, ``categories`` has one entry) or ``"embedding"`` (one model
for several categories, a learnt category embedding is appended to the network inputs).

Weights are stored only as safetensors plus a JSON config (:func:`save_isp`, :func:`load_isp`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
import torch
from torch import nn

from dmap.errors import ModelFileError
from dmap.types import CATEGORIES

__all__ = [
    "DEFAULT_CATEGORIES",
    "ISPCheckpointError",
    "ISPConfig",
    "ISPModel",
    "load_isp",
    "uv_cell_centres",
    "save_isp",
]

DEFAULT_CATEGORIES = CATEGORIES  # dmap.types.CATEGORIES, the index order of category embeddings


class ISPCheckpointError(ModelFileError, ValueError):
    """A stored ISP model does not match its JSON config (message names the file and the mismatch)."""


@dataclass
class ISPConfig:
    """ISP architecture and bookkeeping.

    Attributes:
        latent_dim: size ``D`` of each garment's latent code ``z``.
        width: hidden width of both MLPs.
        depth: number of hidden layers of each MLP (the input is re-injected after ``depth // 2``).
        num_frequencies: Fourier octaves ``F`` of the UV encoding (``2 + 4F`` features).
        label_names: names of the boundary labels; the pattern net has ``len(label_names)`` logits.
        seam_prefix: labels whose name starts with this are seams (sewn front to back).
        num_garments: number of training garments (rows of the latent table).
        categories: garment categories the model covers (one entry for ``"per_category"``).
        conditioning: ``"per_category"`` or ``"embedding"``.
        category_embedding_dim: size of the category embedding (``"embedding"`` only).
        latent_init_std: standard deviation of the initial latent codes.
        rest_anchor: ``"joint"`` (positions relative to the category's anchor joint of the rest
            body, ``dmap.isp.anchor``: bodies differ in height by tens of centimetres, which absolute
            positions cannot follow) or ``"none"`` (the atlas gives absolute rest positions, as in
            ``disp-v1``/``disp-v2``; a stored config without the key is read as ``"none"``).
    """

    latent_dim: int = 32
    width: int = 256
    depth: int = 5
    num_frequencies: int = 6
    label_names: tuple[str, ...] = ("free", "seam_side")
    seam_prefix: str = "seam_"
    num_garments: int = 1
    categories: tuple[str, ...] = ("skirt",)
    conditioning: str = "per_category"
    category_embedding_dim: int = 8
    latent_init_std: float = 0.01
    rest_anchor: str = "joint"

    def __post_init__(self) -> None:
        object.__setattr__(self, "label_names", tuple(self.label_names))
        object.__setattr__(self, "categories", tuple(self.categories))
        if self.conditioning not in ("per_category", "embedding"):
            raise ValueError(f"ISPConfig.conditioning must be 'per_category' or 'embedding', "
                             f"got {self.conditioning!r}")
        if self.conditioning == "per_category" and len(self.categories) != 1:
            raise ValueError("ISPConfig: conditioning='per_category' needs exactly one category, "
                             f"got {self.categories}")
        if not self.label_names:
            raise ValueError("ISPConfig.label_names must not be empty")
        if self.rest_anchor not in ("none", "joint"):
            raise ValueError(f"ISPConfig.rest_anchor must be 'none' or 'joint', got {self.rest_anchor!r}")
        if self.num_garments < 1 or self.latent_dim < 1 or self.depth < 1 or self.width < 1:
            raise ValueError(f"ISPConfig: sizes must be positive: {self}")

    @property
    def num_labels(self) -> int:
        """Number of boundary labels ``L``."""
        return len(self.label_names)

    @property
    def seam_label_ids(self) -> tuple[int, ...]:
        """Indices of the labels that are sewn (name starts with :attr:`seam_prefix`)."""
        return tuple(i for i, n in enumerate(self.label_names) if n.startswith(self.seam_prefix))

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = dataclasses.asdict(self)
        d["label_names"] = list(self.label_names)
        d["categories"] = list(self.categories)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ISPConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``. A config stored before
        ``rest_anchor`` existed has absolute rest positions (``"none"``)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"ISPConfig: unknown keys {sorted(unknown)}")
        return cls(**{"rest_anchor": "none", **d})


class FourierEncoding(nn.Module):
    """Axis-aligned Fourier features of UV points.

    ``(u, v) -> (u, v, sin(2^k pi u), sin(2^k pi v), cos(2^k pi u), cos(2^k pi v))_{k < F}``.
    """

    def __init__(self, num_frequencies: int) -> None:
        super().__init__()
        self.num_frequencies = num_frequencies
        self.register_buffer(
            "frequencies", math.pi * 2.0 ** torch.arange(num_frequencies, dtype=torch.float32),
            persistent=False)

    @property
    def out_dim(self) -> int:
        """Number of output features ``2 + 4F``."""
        return 2 + 4 * self.num_frequencies

    def forward(self, uv: torch.Tensor) -> torch.Tensor:
        """Encodes UV points.

        Args:
            uv: ``(N, 2)``.

        Returns:
            ``(N, 2 + 4F)``.
        """
        x = uv[:, :, None] * self.frequencies            # (N, 2, F)
        x = x.flatten(1)
        return torch.cat([uv, torch.sin(x), torch.cos(x)], dim=1)


class SkipMLP(nn.Module):
    """MLP with SiLU activations; the input is concatenated again after ``depth // 2`` layers."""

    def __init__(self, in_dim: int, out_dim: int, width: int, depth: int) -> None:
        super().__init__()
        self.skip_at = depth // 2 if depth > 1 else -1
        layers = []
        d = in_dim
        for i in range(depth):
            if i == self.skip_at:
                d += in_dim
            layers.append(nn.Linear(d, width))
            d = width
        self.hidden = nn.ModuleList(layers)
        self.out = nn.Linear(width, out_dim)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Args: x ``(N, in_dim)``. Returns: ``(N, out_dim)``."""
        h = x
        for i, layer in enumerate(self.hidden):
            if i == self.skip_at:
                h = torch.cat([h, x], dim=1)
            h = self.act(layer(h))
        return self.out(h)


class ISPModel(nn.Module):
    """Implicit Sewing Pattern: latent table, pattern net ``I_Theta`` and atlas net ``A_Phi``.

    Buffers (saved with the weights):
        garment_category ``(num_garments,) int64``: category index of each training latent.
        position_mean ``(C, 3)``, position_scale ``(C,)``: per-category rest-position normalisation.
    """

    def __init__(self, config: ISPConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoding = FourierEncoding(c.num_frequencies)
        cat_dim = c.category_embedding_dim if c.conditioning == "embedding" else 0
        self.latents = nn.Embedding(c.num_garments, c.latent_dim)
        nn.init.normal_(self.latents.weight, std=c.latent_init_std)
        if cat_dim:
            self.category_embedding = nn.Embedding(len(c.categories), cat_dim)
            nn.init.normal_(self.category_embedding.weight, std=0.1)
        else:
            self.category_embedding = None
        pe = self.encoding.out_dim
        self.pattern_net = SkipMLP(pe + c.latent_dim + cat_dim, 2 * (1 + c.num_labels),
                                   c.width, c.depth)
        self.atlas_net = SkipMLP(pe + 1 + c.latent_dim + cat_dim, 3, c.width, c.depth)
        self.register_buffer("garment_category", torch.zeros(c.num_garments, dtype=torch.int64))
        self.register_buffer("position_mean", torch.zeros(len(c.categories), 3))
        self.register_buffer("position_scale", torch.ones(len(c.categories)))

    # ------------------------------------------------------------------ helpers
    def category_index(self, category: str | int | torch.Tensor | None, n: int) -> torch.Tensor:
        """Category indices for ``n`` points.

        Args:
            category: a category name, an index, an ``(n,)`` index tensor, or ``None`` (the first
                category; only allowed for per-category models).
            n: number of points.

        Returns:
            ``(n,) int64``.
        """
        if category is None:
            if len(self.config.categories) != 1:
                raise ValueError("ISPModel: category is required for a multi-category model "
                                 f"({self.config.categories})")
            category = 0
        if isinstance(category, str):
            if category not in self.config.categories:
                raise ValueError(f"ISPModel: unknown category {category!r}; "
                                 f"known: {self.config.categories}")
            category = self.config.categories.index(category)
        idx = torch.as_tensor(category, dtype=torch.int64, device=self.position_mean.device)
        if idx.ndim == 0:
            idx = idx.expand(n)
        if idx.shape != (n,):
            raise ValueError(f"ISPModel: category must be scalar or ({n},), got {tuple(idx.shape)}")
        return idx

    def _inputs(self, uv: torch.Tensor, z: torch.Tensor, category) -> list[torch.Tensor]:
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"ISPModel: uv must be (N, 2), got {tuple(uv.shape)}")
        n = uv.shape[0]
        if z.ndim == 1:
            z = z[None].expand(n, -1)
        if z.shape != (n, self.config.latent_dim):
            raise ValueError(f"ISPModel: z must be ({self.config.latent_dim},) or "
                             f"({n}, {self.config.latent_dim}), got {tuple(z.shape)}")
        parts = [self.encoding(uv), z]
        if self.category_embedding is not None:
            parts.append(self.category_embedding(self.category_index(category, n)))
        return parts

    # ------------------------------------------------------------------ networks
    def pattern(self, uv: torch.Tensor, z: torch.Tensor,
                category: str | int | torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pattern net ``(s, l) = I_Theta(u, z)`` for front and back panels.

        Args:
            uv: UV points ``(N, 2)``.
            z: latent ``(D,)`` (shared) or ``(N, D)``.
            category: see :meth:`category_index` (ignored by per-category models).

        Returns:
            ``(sdf, logits)``: ``sdf (N, 2)`` (column 0 front, 1 back; negative inside) and label
            logits ``(N, 2, L)``.
        """
        out = self.pattern_net(torch.cat(self._inputs(uv, z, category), dim=1))
        sdf = out[:, :2]
        logits = out[:, 2:].reshape(-1, 2, self.config.num_labels)
        return sdf, logits

    def atlas(self, uv: torch.Tensor, side: torch.Tensor, z: torch.Tensor,
              category: str | int | torch.Tensor | None = None,
              normalised: bool = False) -> torch.Tensor:
        """Atlas net ``X = A_Phi(u, z)``: 3D rest position of a panel point.

        Args:
            uv: UV points ``(N, 2)``.
            side: ``(N,)`` panel side, +1 front / -1 back.
            z: latent ``(D,)`` or ``(N, D)``.
            category: see :meth:`category_index`.
            normalised: return normalised positions instead of metres.

        Returns:
            ``(N, 3)`` positions (metres unless ``normalised``).
        """
        parts = self._inputs(uv, z, category)
        side = torch.as_tensor(side, dtype=uv.dtype, device=uv.device).reshape(-1, 1)
        parts.insert(1, side.expand(uv.shape[0], 1))
        x = self.atlas_net(torch.cat(parts, dim=1))
        if normalised:
            return x
        idx = self.category_index(category, uv.shape[0])
        return self.position_mean[idx] + self.position_scale[idx, None] * x

    def normalise_positions(self, x: torch.Tensor, category) -> torch.Tensor:
        """Metres -> normalised positions. Args: x ``(N, 3)``. Returns ``(N, 3)``."""
        idx = self.category_index(category, x.shape[0])
        return (x - self.position_mean[idx]) / self.position_scale[idx, None]

    def denormalise_positions(self, x: torch.Tensor, category) -> torch.Tensor:
        """Normalised positions -> metres. Args: x ``(N, 3)``. Returns ``(N, 3)``."""
        idx = self.category_index(category, x.shape[0])
        return self.position_mean[idx] + self.position_scale[idx, None] * x

    def pattern_grid(self, z: torch.Tensor, resolution: int, category=None,
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pattern net evaluated on the cell centres of an ``R x R`` UV map.

        Args:
            z: latent ``(D,)``.
            resolution: ``R``.
            category: see :meth:`category_index`.

        Returns:
            ``(sdf, logits)``: ``(2, R, R)`` and ``(2, L, R, R)``, panel 0 front, 1 back, row 0 top.
        """
        uv = uv_cell_centres(resolution, device=z.device, dtype=z.dtype)
        sdf, logits = self.pattern(uv, z, category)
        r = resolution
        return (sdf.T.reshape(2, r, r),
                logits.permute(1, 2, 0).reshape(2, self.config.num_labels, r, r))

    def mean_latent(self, category: str | int | None = None) -> torch.Tensor:
        """Mean of the training latents (of one category if given). Returns ``(D,)``."""
        w = self.latents.weight
        if category is not None and len(self.config.categories) > 1:
            c = int(self.category_index(category, 1)[0])
            sel = self.garment_category == c
            if not bool(sel.any()):
                raise ValueError(f"ISPModel: no training latent of category {category!r}")
            w = w[sel]
        return w.mean(dim=0)


def uv_cell_centres(resolution: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Cell centres of an ``R x R`` UV map, flattened row-major.

    Args:
        resolution: ``R``.

    Returns:
        ``(R * R, 2)``; entry ``i * R + j`` is ``(-1 + (j + .5) 2/R, 1 - (i + .5) 2/R)``.
    """
    c = -1.0 + (torch.arange(resolution, device=device, dtype=dtype) + 0.5) * 2.0 / resolution
    v, u = torch.meshgrid(-c, c, indexing="ij")
    return torch.stack([u, v], dim=-1).reshape(-1, 2)


# ---------------------------------------------------------------------- storage
def _paths(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    if p.suffix == ".json":
        p = p.with_suffix(".safetensors")
    elif p.suffix != ".safetensors":
        p = p.with_name(p.name + ".safetensors")
    return p, p.with_suffix(".json")


def save_isp(model: ISPModel, path: str | Path) -> tuple[Path, Path]:
    """Saves weights as safetensors and the config as JSON beside it.

    Args:
        model: the model.
        path: ``something.safetensors``; the config goes to ``something.json``.

    Returns:
        ``(weights_path, config_path)``.
    """
    from safetensors.torch import save_file

    weights, cfg = _paths(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    save_file(state, str(weights), metadata={"format": "dmap.isp", "version": "1"})
    cfg.write_text(json.dumps({"format": "dmap.isp", "version": 1,
                               "config": model.config.to_dict()}, indent=2))
    return weights, cfg


def load_isp(path: str | Path, map_location: str = "cpu") -> ISPModel:
    """Loads a model saved by :func:`save_isp`, checking tensors against the config.

    Args:
        path: the ``.safetensors`` file (or its ``.json``).
        map_location: device for the tensors.

    Returns:
        The model in eval mode.

    Raises:
        ISPCheckpointError: a file is missing, or a tensor is missing, unexpected, or of the wrong
            shape/dtype for the config (one line naming the file and the mismatch).
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    weights, cfg = _paths(path)
    if not cfg.is_file():
        raise ISPCheckpointError(f"{cfg}: ISP config file not found")
    if not weights.is_file():
        raise ISPCheckpointError(f"{weights}: ISP weights file not found")
    try:
        meta = json.loads(cfg.read_text())
        config = ISPConfig.from_dict(meta["config"])
    except (ValueError, KeyError, TypeError) as err:
        raise ISPCheckpointError(f"{cfg}: invalid ISP config: {err}") from None
    model = ISPModel(config)
    expected = model.state_dict()
    try:
        state = load_file(str(weights), device=map_location)
    except (SafetensorError, OSError) as err:
        raise ISPCheckpointError(f"{weights}: cannot read safetensors: {err}") from None
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing:
        raise ISPCheckpointError(f"{weights}: missing tensor(s) {missing} required by {cfg.name}")
    if unexpected:
        raise ISPCheckpointError(f"{weights}: unexpected tensor(s) {unexpected} for {cfg.name}")
    for name, ref in expected.items():
        got = state[name]
        if tuple(got.shape) != tuple(ref.shape):
            raise ISPCheckpointError(
                f"{weights}: tensor '{name}' has shape {tuple(got.shape)} but {cfg.name} "
                f"expects {tuple(ref.shape)}")
        if got.dtype != ref.dtype:
            raise ISPCheckpointError(
                f"{weights}: tensor '{name}' has dtype {got.dtype} but {cfg.name} "
                f"expects {ref.dtype}")
    model.load_state_dict(state)
    model.to(map_location)
    return model.eval()
