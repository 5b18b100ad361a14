"""Making synthetic samples: body, pattern, sewing, motion, drape, view; and a resumable batch run.

One sample is fully determined by ``(seed, category, index)``: the generator derives every random
choice from ``np.random.default_rng([seed, category_id, index, attempt])``. A batch run skips the
samples whose files exist, writes each file atomically, and spreads the work over worker
processes (warp's CPU kernels are single-threaded: one worker per core).
"""

from __future__ import annotations

import json
import math
import os
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dmap.types import CATEGORIES


@dataclass
class SynthConfig:
    """Settings of the synthetic world (the ``dmap-synth`` config).

    Attributes:
        out_dir: dataset root; samples go to ``<out_dir>/<category>/<index:06d>.npz``.
        categories: which garment categories to make.
        count: samples per category (indices ``start .. start + count - 1``).
        start: first index.
        seed: global seed; a sample's randomness derives from (seed, category, index).
        workers: worker processes (one per core is the most that helps).
        resolution: image resolution the samples render at on load (stored in docs only; the
            renders are not stored).
        edge_length: garment edge length in metres when ``target_vertices`` is 0.
        target_vertices: choose each garment's edge length so that its mesh has about this many
            vertices (a long skirt and a short top then cost the same to drape); 0 disables.
        body_resolution: ``"full"`` or ``"low"`` anny mesh for the collider and the stored body.
        motion_frames: length of each procedural motion sequence (frames at 60 fps).
        min_frame: earliest frame of the motion a sample may be taken from.
        view_angle_deg: the view rotation about the vertical axis is uniform in +-this.
        max_penetration: reject a drape with more than this fraction of vertices inside the body.
        attempts: how many draws to try before a sample is recorded as failed.
        embed_body: store the body mesh in the file (for shipped examples) instead of rebuilding it.
        view_angle_min_deg: the view rotation's magnitude is at least this (uniform in
            ``[min, view_angle_deg]`` with a random sign); 0 keeps the uniform +-``view_angle_deg``.
        motion_kinds: the motion kinds to draw from (evenly); empty: every kind with
            ``dmap.synth.motion.KIND_WEIGHTS``.
        motion_amplitude: factor on the sampled motion's amplitudes (:data:`MOTION_AMPLITUDES`;
            the joint limits still apply); 1 keeps them.
        shape_edges: phenotype name -> ``[lo, hi]``: that value of the sampled body is replaced by
            ``lo`` or ``hi`` (even odds), putting the body at the ends of the range; empty keeps
            ``dmap.synth.body.sample_shape``'s draw.
        garment_draws: draw the garment parameters this many times and keep the draw whose values
            lie farthest from the middle of their ranges (:func:`garment_extremeness`); 1 keeps the
            first draw.

    The last five settings make the out-of-distribution "hard" split (``conf/synth_hard.yaml``,
    ``docs/cases.md``); their defaults leave every sample as it was.
    """

    out_dir: str = "data/synth"
    categories: list = field(default_factory=lambda: list(CATEGORIES))
    count: int = 1
    start: int = 0
    seed: int = 0
    workers: int = 1
    resolution: int = 128
    edge_length: float = 0.02
    target_vertices: int = 2000
    body_resolution: str = "full"
    motion_frames: int = 90
    min_frame: int = 20
    view_angle_deg: float = 45.0
    max_penetration: float = 0.01
    attempts: int = 3
    embed_body: bool = False
    view_angle_min_deg: float = 0.0
    motion_kinds: list = field(default_factory=list)
    motion_amplitude: float = 1.0
    shape_edges: dict = field(default_factory=dict)
    garment_draws: int = 1

    def validate(self) -> None:
        """Raise :class:`ConfigError` with a one-line message for a bad setting."""
        from dmap.errors import ConfigError

        for c in self.categories:
            if c not in CATEGORIES:
                raise ConfigError(f"unknown category {c!r}; expected one of {', '.join(CATEGORIES)}")
        checks = [
            ("count", self.count >= 0, ">= 0"), ("start", self.start >= 0, ">= 0"),
            ("workers", self.workers >= 1, ">= 1"), ("resolution", 16 <= self.resolution <= 2048, "in [16, 2048]"),
            ("edge_length", 0.003 <= self.edge_length <= 0.1, "in [0.003, 0.1] metres"),
            ("target_vertices", self.target_vertices == 0 or 200 <= self.target_vertices <= 50000,
             "0 or in [200, 50000]"),
            ("motion_frames", self.motion_frames >= 1, ">= 1"),
            ("min_frame", 0 <= self.min_frame < self.motion_frames, "in [0, motion_frames)"),
            ("view_angle_deg", 0 <= self.view_angle_deg <= 180, "in [0, 180]"),
            ("max_penetration", 0 <= self.max_penetration <= 1, "in [0, 1]"),
            ("attempts", self.attempts >= 1, ">= 1"),
            ("view_angle_min_deg", 0 <= self.view_angle_min_deg <= self.view_angle_deg, "in [0, view_angle_deg]"),
            ("motion_amplitude", 0 < self.motion_amplitude <= 3, "in (0, 3]"),
            ("garment_draws", 1 <= self.garment_draws <= 100, "in [1, 100]"),
        ]
        for name, ok, rule in checks:
            if not ok:
                raise ConfigError(f"synth.{name} = {getattr(self, name)!r} is invalid; it must be {rule}")
        if self.body_resolution not in ("full", "low"):
            raise ConfigError(f"synth.body_resolution = {self.body_resolution!r}; use 'full' or 'low'")
        from dmap.body import SHAPE_NAMES
        from dmap.synth.motion import MOTION_KINDS

        for kind in self.motion_kinds:
            if kind not in MOTION_KINDS:
                raise ConfigError(f"synth.motion_kinds: unknown kind {kind!r}; expected some of {', '.join(MOTION_KINDS)}")
        for name, bounds in dict(self.shape_edges).items():
            if name not in SHAPE_NAMES:
                raise ConfigError(f"synth.shape_edges: unknown phenotype {name!r}; expected some of {', '.join(SHAPE_NAMES)}")
            ok = isinstance(bounds, (list, tuple)) and len(bounds) == 2
            if not ok or not 0.0 <= float(bounds[0]) <= float(bounds[1]) <= 1.0:
                raise ConfigError(f"synth.shape_edges.{name} = {bounds!r}; give [lo, hi] with 0 <= lo <= hi <= 1")


MOTION_AMPLITUDES = ("hip_amplitude", "knee_amplitude", "arm_swing", "elbow", "arm_raise", "leg_amplitude", "twist")
"""The motion parameters ``SynthConfig.motion_amplitude`` scales (walk and dance amplitudes; the
turn's yaw is a view change and stays)."""


def garment_extremeness(params: Any) -> float:
    """How far garment parameters lie from the middle of their valid ranges: the mean over the
    fields of ``|2 t - 1|``, ``t`` the value's position in its ``RANGES`` interval (0 = every value
    mid-range, 1 = every value at a limit)."""
    ranges = type(params).RANGES
    t = [(float(getattr(params, k)) - lo) / (hi - lo) for k, (lo, hi) in ranges.items()]
    return float(np.mean(np.abs(2.0 * np.clip(t, 0.0, 1.0) - 1.0)))


def _sample_body_shape(rng: np.random.Generator, config: SynthConfig) -> Any:
    from dataclasses import replace

    from dmap.synth.body import sample_shape

    shape = sample_shape(rng)
    edges = {k: dict(config.shape_edges)[k] for k in sorted(config.shape_edges)}
    if not edges:
        return shape
    return replace(shape, **{k: float(b[int(rng.integers(2))]) for k, b in edges.items()})


def _sample_garment_params(category: str, rng: np.random.Generator, body: Any, config: SynthConfig) -> Any:
    from dmap.synth.patterns import sample_params

    draws = [sample_params(category, rng, body) for _ in range(config.garment_draws)]
    return max(draws, key=garment_extremeness) if len(draws) > 1 else draws[0]


def _sample_motion(rng: np.random.Generator, config: SynthConfig) -> Any:
    from dmap.synth.motion import make_motion, sample_motion

    kind = str(config.motion_kinds[int(rng.integers(len(config.motion_kinds)))]) if config.motion_kinds else None
    motion = sample_motion(rng, kind, num_frames=config.motion_frames)
    if config.motion_amplitude == 1.0:
        return motion
    params = {k: v * config.motion_amplitude if k in MOTION_AMPLITUDES else v for k, v in motion.params.items()}
    return make_motion(motion.kind, config.motion_frames, blend_frames=motion.blend_frames, **params)


def _sample_view_angle(rng: np.random.Generator, config: SynthConfig) -> float:
    """The view rotation in radians."""
    if config.view_angle_min_deg == 0:
        return math.radians(float(rng.uniform(-config.view_angle_deg, config.view_angle_deg)))
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return math.radians(sign * float(rng.uniform(config.view_angle_min_deg, config.view_angle_deg)))


def sample_path(root: str | os.PathLike, category: str, index: int) -> Path:
    """Where sample ``index`` of ``category`` is stored."""
    return Path(root) / category / f"{index:06d}.npz"


def generate_sample(category: str, index: int, config: SynthConfig,
                    log: Callable[[str], None] | None = None) -> Any:
    """Make one sample (not saved). Returns a ``dmap.synth.dataset.SyntheticSample``.

    Raises:
        RuntimeError: no attempt produced a drape within ``config.max_penetration`` (a draw whose
            drape raised or diverged counts as a failed attempt and is redrawn).
    """
    from dmap.body import BodyModel
    from dmap.synth.body import measurements
    from dmap.synth.dataset import RenderSettings, SyntheticSample
    from dmap.synth.drape import DrapeSettings, drape
    from dmap.synth.patterns import make_pattern
    from dmap.synth.sewing import triangulate_pattern

    cat_id = CATEGORIES.index(category)
    last_error = "no attempt"
    for attempt in range(config.attempts):
        t0 = time.perf_counter()
        rng = np.random.default_rng([config.seed, cat_id, index, attempt])
        model = BodyModel(config.body_resolution)
        shape = _sample_body_shape(rng, config)
        params = _sample_garment_params(category, rng, measurements(model.forward(shape)), config)
        pattern = make_pattern(category, params)
        edge_length = config.edge_length
        garment = triangulate_pattern(pattern, edge_length=edge_length)
        if config.target_vertices:
            edge_length = edge_length_for(garment, config.target_vertices, edge_length)
            garment = triangulate_pattern(pattern, edge_length=edge_length)
        t_pattern = time.perf_counter() - t0
        motion = _sample_motion(rng, config)
        frame = int(rng.integers(config.min_frame, config.motion_frames))
        try:
            result = drape(garment, model, shape, motion, frame, DrapeSettings(), rng)
        except (ValueError, RuntimeError, FloatingPointError) as exc:  # a draw the drape cannot handle
            last_error = f"attempt {attempt}: {type(exc).__name__}: {exc}"
            if log:
                log(f"{category}/{index}: {last_error}; retrying")
            continue
        t_drape = time.perf_counter() - t0 - t_pattern
        stats = {k: (float(v) if isinstance(v, (int, float, np.floating, np.integer)) else v)
                 for k, v in dict(result.stats).items()}
        pen = float(stats.get("inside_fraction", stats.get("penetration_fraction", 0.0)))
        if not math.isfinite(pen) or pen > config.max_penetration or not np.isfinite(result.vertices).all():
            last_error = f"attempt {attempt}: penetration {pen:.4f} > {config.max_penetration}"
            if log:
                log(f"{category}/{index}: {last_error}; retrying")
            continue
        posed_body = model.forward(shape, motion.poses[frame])
        view = _sample_view_angle(rng, config)
        info = {
            "motion": getattr(motion, "kind", "unknown"), "frame_index": frame, "attempt": attempt,
            "drape": stats, "seconds": {"pattern": round(t_pattern, 3), "drape": round(t_drape, 3)},
            "num_vertices": int(garment.num_vertices),
        }
        return SyntheticSample(
            category=category, index=index, seed=config.seed, pattern_json=pattern.to_json(),
            edge_length=edge_length, body_params=posed_body.params(),
            posed_vertices=np.asarray(result.vertices, np.float32),
            rest_vertices=np.asarray(result.rest_vertices, np.float32),
            view_angle=view, appearance_seed=int(rng.integers(0, 2**31 - 1)), info=info,
            render_settings=RenderSettings(resolution=config.resolution),
        )
    raise RuntimeError(f"{category}/{index}: no acceptable drape after {config.attempts} attempts ({last_error})")


def edge_length_for(garment: Any, target_vertices: int, current: float) -> float:
    """Edge length that gives about ``target_vertices`` for this garment's fabric area.

    A mesh of near-equilateral triangles with edge ``e`` over area ``A`` has about
    ``A / (0.866 e^2)`` vertices; the result is rounded to 0.5 mm (so it is stable) and clipped to
    [1 cm, 4 cm].
    """
    area = float(garment.rest_face_areas().sum())
    vertices = max(int(garment.num_vertices), 1)
    # calibrate the constant on the mesh we have rather than trusting the ideal one
    k = vertices * current**2 / max(area, 1e-9)
    e = math.sqrt(k * area / target_vertices)
    return float(min(max(round(e * 2000) / 2000, 0.01), 0.04))


def _worker_init() -> None:
    """Set up a pool worker: one torch thread, and no life beyond the parent's.

    The parent alone handles Ctrl-C (the terminal sends SIGINT to the whole process group; the
    parent's ``Pool`` exit then terminates the workers), and on Linux the kernel sends a worker
    SIGTERM when its parent dies, however it dies (``PR_SET_PDEATHSIG``): without it a spawned
    worker blocked on the task queue outlived a killed parent and kept a core busy.
    """
    import signal

    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    torch.set_num_threads(1)


def _die_with_parent() -> None:
    """Ask the kernel for SIGTERM when the parent process ends (Linux; a no-op elsewhere)."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent ended before the request took effect
        os._exit(1)


def _make_one(args: tuple[str, int, dict]) -> tuple[str, int, str | None, float]:
    category, index, cfg_dict = args
    config = SynthConfig(**cfg_dict)
    t0 = time.perf_counter()
    try:
        sample = generate_sample(category, index, config)
        sample.save(sample_path(config.out_dir, category, index), embed_body=config.embed_body)
        return category, index, None, time.perf_counter() - t0
    except Exception as exc:  # recorded in failures.jsonl; the batch goes on
        return category, index, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}", time.perf_counter() - t0


def pending_tasks(config: SynthConfig) -> list[tuple[str, int]]:
    """The (category, index) pairs of the run whose files do not exist yet (for resumption)."""
    todo = []
    for index in range(config.start, config.start + config.count):
        for category in config.categories:
            if not sample_path(config.out_dir, category, index).exists():
                todo.append((category, index))
    return todo


def run_batch(config: SynthConfig, progress: bool = True) -> dict:
    """Generate every missing sample of ``config``; returns counts and timings.

    Interrupting the run loses at most the samples in flight: each file is written atomically,
    and a rerun with the same settings continues with the missing ones.
    """
    import multiprocessing as mp

    from tqdm import tqdm

    config.validate()
    root = Path(config.out_dir)
    root.mkdir(parents=True, exist_ok=True)
    (root / "synth_config.json").write_text(json.dumps(asdict(config), indent=2) + "\n")
    todo = pending_tasks(config)
    cfg = asdict(config)
    done, failed, seconds = 0, 0, []
    bar = tqdm(total=len(todo), desc="dmap-synth", unit="sample", disable=not progress)
    failures = root / "failures.jsonl"

    def record(item: tuple[str, int, str | None, float]) -> None:
        nonlocal done, failed
        category, index, error, secs = item
        if error is None:
            done += 1
            seconds.append(secs)
        else:
            failed += 1
            with failures.open("a") as fh:
                fh.write(json.dumps({"category": category, "index": index, "error": error}) + "\n")
        bar.update(1)
        bar.set_postfix(ok=done, failed=failed)

    tasks = [(c, i, cfg) for c, i in todo]
    if config.workers == 1 or len(tasks) <= 1:
        import torch

        torch.set_num_threads(1)  # as a pool worker would; Ctrl-C stays with this process
        for t in tasks:
            record(_make_one(t))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(config.workers, initializer=_worker_init, maxtasksperchild=50) as pool:
            for item in pool.imap_unordered(_make_one, tasks):
                record(item)
    bar.close()
    return {"generated": done, "failed": failed, "skipped_existing": config.count * len(config.categories) - len(todo),
            "seconds_per_sample": float(np.mean(seconds)) if seconds else None}


def fixture_config(out_dir: str | os.PathLike, categories: Sequence[str] = CATEGORIES) -> SynthConfig:
    """Settings of the tiny test fixture: one sample per category, low-res body (stored in the file),
    short motion."""
    return SynthConfig(out_dir=str(out_dir), categories=list(categories), count=1, resolution=64, embed_body=True,
                       edge_length=0.03, target_vertices=0, body_resolution="low", motion_frames=30,
                       min_frame=10)
