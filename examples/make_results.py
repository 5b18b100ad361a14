"""Write ``docs/results.md``: every evaluated configuration on a synthetic test split, one command.

Run ``python examples/make_results.py --data data/synth --split test [--per-category 20] [--jobs 2]``.
Each configuration below is evaluated with ``dmap-evaluate`` (same configs as
``dmap-reconstruct``); configurations whose weights are not shipped yet are listed as skipped.
The tables are regenerated; a hand-written section of an existing file, from its
"## Reading these numbers" heading on, is kept as it is (update its numbers by hand).
``--work DIR`` keeps every row's evaluation and reuses the finished ones, so an interrupted run
resumes row by row; a finished one whose run key is not the one its configuration composes today
(a changed default) is moved aside to ``<category>.<old key>`` and evaluated again. ``--only TEXT`` (repeatable) re-evaluates only the rows whose title contains one of the texts and
copies every other table from the existing file (a row it does not have yet is evaluated); the
header then names the rows of the last run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from datetime import date
from pathlib import Path

from dmap.evaluate import markdown_table, summarise
from dmap.evaluation.store import PRIOR_FOLDER
from dmap.export.bundle import SHIPPED

REPO = Path(__file__).resolve().parents[1]

NOTES_HEADING = "## Reading these numbers"  # from here on docs/results.md is written by hand

NO_CARVING = ["garment_prior.carving.distance=0", "garment_prior.latent_fit.hinge_margin=0",  # before carving
              "garment_prior.carving.cut=0"]

GROUND_TRUTH_MAPPING = ["back_normal_model=oracle", "mapping_model=oracle"]
"""The ground-truth mapping protocol (``experiment=ground_truth_mapping``, spelled out so that a row
can name its own experiment): every observation from the sample."""

NO_REFINE = ["body_refiner=none", "garment_refiner=none"]
"""``experiment=no_refine`` spelled out, for rows that name another experiment: the prior (or a
baseline) measured alone."""

GRID_128 = "garment_prior.grid_resolution=128"
"""The 128 rest-mesh grid, named by the ground-truth-mapping rows that were measured with it (the
skinned start's were chosen with it, 128 against 64); the default, 96, was chosen with the learned
mapping (docs/results.md)."""

_GROUND_TRUTH_ROWS = [
    ("Upper bound: every stage from ground truth (checks the evaluation itself)", ["garment_prior=oracle"]),
    ("Completion baseline: nearest-neighbour fill of U~ in the true panel mask, front and back observed",
     ["garment_prior=nearest_fill"]),
    ("Completion baseline, back half of the observations removed (front view only)",
     ["garment_prior=nearest_fill", "experiment=front_normal_only"]),
    ("Completion baseline: nearest-neighbour fill of U~ in the ISP-fitted pattern (the one DISP uses), front and back observed",
     ["garment_prior=nearest_fill", "garment_prior.rest_from=isp"]),
    ("Completion baseline in the ISP-fitted pattern, back half removed",
     ["garment_prior=nearest_fill", "garment_prior.rest_from=isp", "experiment=front_normal_only"]),
    ("ISP baseline: the ISP-fitted rest garment skinned to the body (experiment=isp_only)", ["experiment=isp_only"]),
    ("ISP baseline with the ground-truth rest garment (deformation by skinning alone)",
     ["experiment=isp_only", "garment_prior.rest_from=oracle"]),
    ("DISP prior (ground-truth mapping, the paper's completion from noise), front and back observed",
     ["garment_prior=disp"]),
    ("DISP prior (ground-truth mapping, the paper's completion from noise), back half removed",
     ["garment_prior=disp", "experiment=front_normal_only"]),
    ("DISP prior from noise with the free-space term (experiment=disp_free_space), front and back observed",
     ["garment_prior=disp", "experiment=disp_free_space"]),
    ("DISP prior from noise with the free-space term, back half removed",
     ["garment_prior=disp", "experiment=front_normal_only", "garment_prior.guidance.silhouette_weight=2"]),
    ("DISP prior started from the nearest fill (experiment=disp_from_nearest), front and back observed",
     ["garment_prior=disp", "experiment=disp_from_nearest"]),
    ("DISP prior started from the nearest fill, back half removed",
     ["garment_prior=disp", "experiment=front_normal_only", "garment_prior.start.kind=nearest_fill",
      "garment_prior.start.strength=0.3", "garment_prior.keep_observed=true"]),
    ("DISP prior started from the skinned ISP rest garment, with the free-space term (experiment=disp_from_skinned), front and back observed",
     ["experiment=disp_from_skinned", GRID_128]),
    ("DISP prior started from the skinned ISP rest garment, with the free-space term, back half removed",
     ["garment_prior=disp", "experiment=front_normal_only", "garment_prior.start.kind=skinned_rest",
      "garment_prior.start.strength=0.05", "garment_prior.keep_observed=true",
      "garment_prior.guidance.silhouette_weight=2", GRID_128]),
    ("Without occlusion by the body (garment_prior.free_space_occlusion=false): DISP prior started from the skinned ISP rest garment, front and back observed",
     ["experiment=disp_from_skinned", GRID_128, "garment_prior.free_space_occlusion=false"]),
    ("Without the silhouette cut (carving and hinge margin only): DISP prior started from the skinned ISP rest garment, front and back observed",
     ["experiment=disp_from_skinned", GRID_128, "garment_prior.carving.cut=0"]),
    ("Without silhouette carving, cut and hinge margin: DISP prior started from the skinned ISP rest garment, front and back observed",
     ["experiment=disp_from_skinned", GRID_128, *NO_CARVING]),
    ("Rest-mesh grid 64 (the plugin default; disp_from_skinned sets 96, these rows 128), without carving, cut and margin: DISP prior started from the skinned ISP rest garment, front and back observed",
     ["experiment=disp_from_skinned", "garment_prior.grid_resolution=64", *NO_CARVING]),
    ("Rest-mesh grid 128: DISP prior (the paper's completion from noise), front and back observed",
     ["garment_prior=disp", GRID_128]),
    ("U~ cells read by the local-plane rule (pipeline.uv_cell_rule=linear): nearest fill in the true panel mask, front and back observed",
     ["garment_prior=nearest_fill", "pipeline.uv_cell_rule=linear"]),
    ("U~ cells by the local-plane rule: nearest fill in the ISP-fitted pattern, front and back observed",
     ["garment_prior=nearest_fill", "garment_prior.rest_from=isp", "pipeline.uv_cell_rule=linear"]),
    ("U~ cells by the local-plane rule: DISP prior started from the skinned ISP rest garment, with the free-space term, without carving, cut and margin, front and back observed",
     ["experiment=disp_from_skinned", GRID_128, "pipeline.uv_cell_rule=linear", *NO_CARVING]),
]

PAPER_ROW = "Learned mapping: the paper's choices (experiment=paper)"

LEARNED_ROWS = [
    ("Learned mapping: the whole method, DISP prior then body and garment refinement (the defaults of dmap-reconstruct)",
     []),
    ("Learned mapping: DISP prior started from the skinned ISP rest garment, no refinement (experiment=no_refine)",
     ["experiment=no_refine"]),
    ("Learned mapping: nearest-neighbour fill of U~ in the ISP-fitted pattern (baseline)",
     ["garment_prior=nearest_fill", "garment_prior.rest_from=isp", *NO_REFINE]),
    ("Learned mapping: ISP baseline, the ISP-fitted rest garment skinned to the body (experiment=isp_only)",
     ["experiment=isp_only"]),
    ("Learned mapping, ablation: displacement field only (experiment=ndf_only, Fig. 8d)", ["experiment=ndf_only"]),
    ("Learned mapping, ablation: free vertices only (experiment=vertex_only, Fig. 8e)", ["experiment=vertex_only"]),
    ("Learned mapping, ablation: front view only, with refinement (experiment=front_normal_only, Fig. 8f)",
     ["experiment=front_normal_only"]),
    (PAPER_ROW, ["experiment=paper"]),
    # ("Learned mapping: DISP prior, the paper's completion from noise (garment_prior=disp)", ["garment_prior=disp"]),
    # measured on 3 garments per category only (the notes below); it costs the most and stays behind
]
"""Rows of the paper's synthetic protocol: ground-truth front normals and body, the shipped back-normal
and mapping networks (the defaults)."""

PRIOR_OF = {LEARNED_ROWS[1][0]: LEARNED_ROWS[0][0]}
"""Rows read from another row's runs: ``experiment=no_refine`` is the whole method's garment prior
before refinement, which ``dmap-evaluate`` scores in the same runs (``<output_dir>/prior/``), so
the prior runs once for both rows (the command shown reproduces the same numbers on its own)."""

WHOLE_SPLIT = {title for title, _ in LEARNED_ROWS[:4]}
"""The main rows (the whole method, the prior alone and the two baselines): always on every garment of
the split, whatever ``--per-category`` says."""

FEW_SAMPLES = {PAPER_ROW: 2}
"""Rows too costly for ``--per-category`` garments, with the number per category they run on (at most
``--per-category``): the paper's schedule takes 3-6 minutes per garment on one core
(``benchmarks/reconstruct.py``, ``docs/results.md``). They stay out of the shared-garments table (it would shrink to
their garments) and get their own, beside the whole method on the same garments."""


def samples_per_category(title: str, args: argparse.Namespace) -> int:
    """How many garments per category a row runs on (0: all)."""
    if title in WHOLE_SPLIT:
        return 0
    if title in FEW_SAMPLES:
        return min(FEW_SAMPLES[title], args.per_category) if args.per_category else FEW_SAMPLES[title]
    return args.per_category

DIFFUSION = ["--back-normals", "runs/mapping-diffusion/back_normals", "--mapping", "runs/mapping-diffusion/mapping"]
"""The diffusion variants (the x0 objective): a local bundle (``docs/mapping.md`` says how it is made;
not shipped, so a clone without it keeps the rows' JSON files as they are)."""
DIFFUSION_TITLE = "diffusion (x0 objective, runs/mapping-diffusion, not shipped)"

IMAGE_BUNDLE = SHIPPED["image_models"].rstrip("/").rsplit("/", 1)[-1]
"""The shipped image-model bundle's name (``mapping-v5``), for the rows' titles."""

IMAGE_MODEL_ROWS = [
    (f"Image models on the validation split: regression (the shipped {IMAGE_BUNDLE})", "val",
     "image_models_val.json", []),
    (f"Image models on the validation split: regression, one pass (the shipped {IMAGE_BUNDLE} without the "
     "mirror average)", "val", "image_models_val_one_pass.json", ["--no-mirror"]),
    (f"Image models on the validation split: {DIFFUSION_TITLE}", "val", "image_models_diffusion_val.json", DIFFUSION),
    (f"Image models on the test split: regression (the shipped {IMAGE_BUNDLE}, the default)", "test",
     "image_models_test.json", []),
    (f"Image models on the test split: {DIFFUSION_TITLE}", "test", "image_models_diffusion_test.json", DIFFUSION),
]
"""Accuracy of the back-normal and mapping networks (``examples/image_model_results.py``), one JSON per
row in ``docs/images/``: ``(title, split, file, options)``. The variants are compared on the
validation split, which chooses the default; the default is reported on the test split. A missing
file, or one whose title ``--only`` names, is measured again (a variant whose weights are not here is
skipped)."""

CONFIGS = [(title, [*GROUND_TRUTH_MAPPING, *overrides, *([] if "experiment=isp_only" in overrides else NO_REFINE)])
           for title, overrides in _GROUND_TRUTH_ROWS] + LEARNED_ROWS
"""Every row; the ground-truth-mapping rows measure the prior alone (no refinement), as they did
before refinement became the default."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(REPO / "data" / "synth"))
    parser.add_argument("--split", default="test")
    parser.add_argument("--per-category", type=int, default=0)
    parser.add_argument("--out", default=str(REPO / "docs" / "results.md"))
    parser.add_argument("--jobs", type=int, default=1,
                        help="rows evaluated at once (each with one torch thread when > 1)")
    parser.add_argument("--work", default=None, metavar="DIR",
                        help="keep each row's dmap-evaluate output in DIR/<row key>/ and reuse a finished "
                             "one (an interrupted run resumes row by row; the key hashes the row's "
                             "title, overrides, data, split, sample count and the shipped bundles' names; "
                             "a folder of another run key than today's configuration is moved aside)")
    parser.add_argument("--only", action="append", default=[], metavar="TEXT",
                        help="re-evaluate only rows whose title contains TEXT (repeatable); keep the others")
    args = parser.parse_args()
    out = Path(args.out)
    old = out.read_text() if out.exists() else ""
    kept = previous_sections(old)
    exe = str(Path(sys.executable).parent / "dmap-evaluate")

    def command(title: str, overrides: list[str]) -> str:
        k = samples_per_category(title, args)
        n = f" --per-category {k}" if k else ""
        return f"`dmap-evaluate --data DATA --split {args.split}{n}" + (" -- " + " ".join(overrides) if overrides else "") + "`"

    def wanted(title: str) -> bool:
        return not (args.only and not any(t in title for t in args.only) and title in kept)

    def evaluate_part(part: tuple[str, list[str], str, Path]) -> str | None:
        """One category of one row into ``folder`` (reused when finished); the failure reason or None."""
        title, overrides, category, folder = part
        if (folder / "results.json").is_file():
            old_key = stored_key(folder)
            if old_key == keys[title]:
                return None
            set_aside(folder, old_key)  # another configuration's results (a changed default): kept, run again
        folder.mkdir(parents=True, exist_ok=True)
        cmd = [exe, "--data", args.data, "--split", args.split, "--out", str(folder), "--title", title,
               "--categories", category]
        if k := samples_per_category(title, args):
            cmd += ["--per-category", str(k)]
        env = dict(os.environ, OMP_NUM_THREADS="1") if args.jobs > 1 else None  # one core per job
        with open(folder / "progress.log", "w") as log:  # one line per sample, to follow a long row
            run = subprocess.run(cmd + ["--", *overrides], stdout=subprocess.DEVNULL, stderr=log, env=env)
        if run.returncode != 0:
            lines = (folder / "progress.log").read_text().strip().splitlines() or ["failed"]
            return lines[-1]
        return None

    def section(title: str, overrides: list[str], folders: list[Path], failures: list[str | None]) -> str:
        if not wanted(title):
            table = kept[title].rstrip("\n")
            if table.endswith("`") and "\n`dmap-evaluate" in table:  # the command as the row is spelled today
                table = table[:table.rindex("\n`dmap-evaluate")].rstrip("\n")
            return mark_kept(table, title, folders, keys[title]) + "\n\n" + command(title, overrides) + "\n"
        reason = next((f for f in failures if f), None)
        if reason is None and title in PRIOR_OF:
            lacking = [f.parent for f in folders if not (f / "results.json").is_file()]
            if lacking:
                reason = (f"{lacking[0]} has no {PRIOR_FOLDER}/ report (its records predate the prior's scores); "
                          f"evaluate the row {PRIOR_OF[title]!r} again")
        if reason:
            print(f"skipped: {title}: {reason}", file=sys.stderr)
            return f"### {title}\n\nSkipped: `{reason}`\n"
        md = markdown_table(summarise(merged_samples(folders)), title)
        print(md, flush=True)
        return md + "\n" + command(title, overrides) + "\n"

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.work) if args.work else Path(tmp)
        parts, rows = [], []
        keys = {title: current_key(overrides, args) for title, overrides in CONFIGS if title not in PRIOR_OF}
        # composed before the pool: Hydra is not thread-safe
        keys.update({title: keys[source] for title, source in PRIOR_OF.items()})
        for title, overrides in CONFIGS:
            if title in PRIOR_OF:  # read from the source row's runs, evaluated with it
                source, source_overrides = next((t, o) for t, o in CONFIGS if t == PRIOR_OF[title])
                base = [root / row_key(source, source_overrides, args) / c for c in CATEGORIES]
                rows.append((title, overrides, [f / PRIOR_FOLDER for f in base]))
                if wanted(title) and not wanted(source):
                    parts += [(source, source_overrides, c, f) for c, f in zip(CATEGORIES, base)]
                continue
            folders = [root / row_key(title, overrides, args) / c for c in CATEGORIES]
            rows.append((title, overrides, folders))
            if wanted(title):
                parts += [(title, overrides, c, f) for c, f in zip(CATEGORIES, folders)]
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:  # categories of rows, in order
            failed = dict(zip([p[3] for p in parts], pool.map(evaluate_part, parts)))
        sections = [section(t, o, fs, [failed.get(f) for f in fs]) for t, o, fs in rows]
    per_category = f" --per-category {args.per_category}" if args.per_category else ""
    header = f"""# Results

Produced by `python examples/make_results.py --data {Path(args.data).name if Path(args.data).is_absolute() else args.data} --split {args.split}{per_category}` on {date.today().isoformat()}.
Medians per category over the `{args.split}` split of the synthetic dataset (`docs/data.md`).
CD: Chamfer distance in cm, point-to-surface (10k area-uniform samples per surface, each
compared with the other mesh's surface, symmetric mean of L2 distances, `dmap.metrics`); CD pts:
the point-to-point CD of many papers (nearest of the other mesh's 10k samples), whose sampling
floor for two triangulations of the same surface is 0.3-0.5 cm on these garments; IoU:
silhouette IoU of the rendered reconstruction against the rendered ground truth, in %; NC:
normal consistency (mean |cos| between each sample's normal and the closest triangle's).
Segmentation, front normals and body are ground truth in every row (the paper's synthetic
protocol). Rows without "Learned mapping" in the title read the back normals and the mapping from
the sample too (`back_normal_model=oracle mapping_model=oracle`, the ground-truth mapping
protocol): they measure the garment prior and completion alone, the upper bound of the learned
pipeline (issue targets: CD under 0.5 cm and IoU over 97% per category; with the back half removed,
CD within 1.5 cm and better than nearest-neighbour filling). The "Learned mapping" rows run the
shipped back-normal and mapping networks (the defaults of `dmap-reconstruct`); the main ones
(the default prior and the two baselines) are always on every garment of the split.
The paper's Table 1 "Ours" (its own data, not dmap's; it does not say which CD it uses, so hold it
against CD pts, the conservative reading): skirt 1.21 / 95.32 / 0.83, trousers 0.74 / 94.00 / 0.88,
shirt 0.85 / 94.02 / 0.89, open shirt 1.19 / 92.48 / 0.82 (CD cm / IoU % / NC).
"""
    if args.only:
        header += (f"The last run (`--only` {', '.join(repr(t) for t in args.only)}) re-evaluated the rows "
                   "whose titles contain those texts; the other tables are from the run before, "
                   "with the same data; a learned-mapping table that this run's shipped bundles did "
                   "not measure says so under it (the ground-truth-mapping rows run no image "
                   "model).\n")
    header += "\n"
    learned = [(t, fs) for t, _, fs in rows if t.startswith("Learned mapping")
               and measured(fs, keys[t])]
    few = [(t, fs) for t, fs in learned if t in FEW_SAMPLES]
    learned = [(t, fs) for t, fs in learned if t not in FEW_SAMPLES]
    shared = shared_garments_section(learned) if len(learned) > 1 else ""
    for row in few if learned else []:
        shared += shared_garments_section([learned[0], row], f"Learned mapping: {row[0].split(': ', 1)[1]} beside the whole method")
    shared += spread_section([(t, fs) for t, fs in learned if t in WHOLE_SPLIT])
    images = image_model_sections(args)
    notes = "\n" + old[old.index(NOTES_HEADING):] if NOTES_HEADING in old else ""  # hand-written, kept
    out.write_text(header + "\n".join(sections) + shared + images + notes)
    print(f"wrote {args.out}")


def image_model_sections(args: argparse.Namespace) -> str:
    """The image-model tables (``IMAGE_MODEL_ROWS``), measured where needed."""
    sys.path.insert(0, str(REPO / "examples"))
    from image_model_results import table

    parts = ["\n## Image models (back normals and mapping)\n\n"
             "Each held-out drape at its own view, ground-truth N_F and body; the mapping model sees the "
             "back-normal model's N_B and back mask, as in the pipeline. (u, v) error in pattern units "
             "([-1, 1]^2; a cell of the 64^2 UV map is 0.031). Diffusion variants: 20 DDIM steps "
             "(`dmap.mapping.settings.SamplingSettings`) with the body-order constraint. D^g is the network's own, before the pipeline fuses it with the normals (`docs/mapping.md`). "
             "Each model's prediction is averaged with its prediction of the scene mirrored left to right, "
             "as the pipeline runs it (`mirror_average`, `dmap.mapping.predict`), except in the rows that "
             "say one pass (`--no-mirror`, as `experiment=paper` runs them).\n"]
    for title, split, name, options in IMAGE_MODEL_ROWS:
        path = REPO / "docs" / "images" / name
        spelled = " ".join(["python examples/image_model_results.py --split", split, *options,
                            "--out", str(path.relative_to(REPO))])
        if not path.is_file() or (args.only and any(t in title for t in args.only)):
            run = subprocess.run([sys.executable, str(REPO / "examples" / "image_model_results.py"), "--data",
                                  args.data, "--split", split, *options, "--title", title, "--out", str(path)],
                                 capture_output=True, text=True, cwd=REPO)
            if run.returncode != 0:
                reason = (run.stderr.strip().splitlines() or ["failed"])[-1]
                parts.append(f"### {title}\n\nSkipped: `{reason}`\n")
                continue
        result = json.loads(path.read_text())
        note = "" if result.get("mirror_average", False) or "--no-mirror" in options else ONE_PASS_NOTE
        parts.append(table(result, title) + note + f"\n`{spelled}`\n")
    return "\n".join(parts)


ONE_PASS_NOTE = ("\nMeasured with one pass per model (a file written before the mirror average, which does not "
                 "record it); `--only` with its title measures it again.\n")
"""The line under an image-model table whose JSON does not say it was mirror-averaged."""


CATEGORIES = ("skirt", "trousers", "shirt", "open_shirt")
"""``dmap.types.CATEGORIES``: each row is evaluated one category at a time (in parallel with ``--jobs``)."""


def merged_samples(folders: list[Path]) -> list:
    """The per-sample results of a row's category folders, as ``dmap.evaluate.SampleResult``."""
    from dmap.evaluate import SampleResult

    out = []
    for folder in folders:
        for s in json.loads((folder / "results.json").read_text())["samples"]:
            metrics = {k: v for k, v in s.items() if k not in ("category", "index", "seconds")}
            out.append(SampleResult(s["category"], s["index"], metrics, s["seconds"]))
    return out


def shared_garments_section(rows: list[tuple[str, list[Path]]],
                            heading: str = "Learned mapping: every row on the garments they share") -> str:
    """The learned-mapping rows compared on the garments every one of them evaluated.

    The main rows cover the whole split and the ablations ``--per-category`` garments, so their
    per-category medians are over different garments; this table restricts every row to the
    garments they share and gives the mean and median of each metric over them, and for each row
    the share of those garments on which it beats the first row (the whole method) by CD.
    """
    import statistics

    samples = {title: {(r.category, r.index): {**r.metrics, "seconds": r.seconds} for r in merged_samples(folders)}
               for title, folders in rows}
    common = sorted(set.intersection(*(set(s) for s in samples.values())))
    if not common:
        return ""
    first = samples[rows[0][0]]
    lines = [f"\n## {heading}\n",
             f"The {len(common)} garments of the `{len(rows)}` learned-mapping rows above that every row evaluated "
             "(the ablations run on fewer garments than the main rows, so their medians above are over "
             "other garments). Mean (median) over those garments; \"CD wins\": the share of them on which the "
             "row's CD is lower than the first row's.\n",
             "| row | CD (cm) | CD pts (cm) | IoU (%) | NC | CD wins | s/sample |", "|---|---|---|---|---|---|---|"]
    for title, _ in rows:
        rs = [samples[title][k] for k in common]

        def cell(metric: str, scale: float = 1.0, digits: int = 3) -> str:
            values = [scale * r[metric] for r in rs]
            return f"{statistics.fmean(values):.{digits}f} ({statistics.median(values):.{digits}f})"

        wins = sum(samples[title][k]["chamfer_cm"] < first[k]["chamfer_cm"] for k in common)
        name = title.split(": ", 1)[1] if ": " in title else title
        lines.append(f"| {name} | {cell('chamfer_cm')} | {cell('chamfer_points_cm')} | {cell('iou', 100, 2)} | "
                     f"{cell('normal_consistency')} | {'-' if title == rows[0][0] else f'{wins}/{len(common)}'} | "
                     f"{statistics.median(r['seconds'] for r in rs):.1f} |")
    return "\n".join(lines) + "\n"


def spread_section(rows: list[tuple[str, list[Path]]]) -> str:
    """The main rows' spread per category: median with its 95% bootstrap interval, and the IQR
    (``dmap.evaluation.report.statistics``, seeded), over every garment of the split."""
    import zlib

    from dmap.evaluation.report import statistics

    if not rows:
        return ""
    metrics = (("chamfer_cm", "CD (cm)", 1.0, 2), ("chamfer_points_cm", "CD pts (cm)", 1.0, 2),
               ("iou", "IoU (%)", 100.0, 2), ("normal_consistency", "NC", 1.0, 3))
    lines = ["\n## The main learned-mapping rows: spread over the split\n",
             "Per category, each metric's median with its 95% bootstrap interval (percentile method, seeded) "
             "in brackets, then the interquartile range; `n` garments.\n",
             "| row | category | n | " + " | ".join(label for _, label, _, _ in metrics) + " |",
             "|---|---|---|" + "---|" * len(metrics)]
    for title, folders in rows:
        results = merged_samples(folders)
        name = title.split(": ", 1)[1] if ": " in title else title
        for cat in (*CATEGORIES, "all"):
            rs = [r for r in results if cat in ("all", r.category)]
            cells = []
            for key, _, scale, digits in metrics:
                st = statistics([scale * r.metrics[key] for r in rs], zlib.crc32(f"{title}/{cat}/{key}".encode()))
                lo, hi = st["ci95"] or (st["median"], st["median"])
                cells.append(f"{st['median']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]; "
                             f"IQR {st['q25']:.{digits}f}-{st['q75']:.{digits}f}")
            lines.append(f"| {name if cat == CATEGORIES[0] else ''} | {cat} | {len(rs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def row_key(title: str, overrides: list[str], args: argparse.Namespace) -> str:
    """Folder name of a row's evaluation under ``--work``: what decides its numbers (the shipped
    bundles by name among them), hashed."""
    import hashlib

    n = samples_per_category(title, args)
    text = "\n".join([title, *overrides, str(Path(args.data).resolve()), args.split, str(n), *SHIPPED.values()])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def current_key(overrides: list[str], args: argparse.Namespace) -> str:
    """The run key (``dmap.evaluation.runkey``) that ``dmap-evaluate`` gives a row's configuration
    today: the composed settings, weights by content. :func:`row_key` names the folder by the row's
    overrides and the shipped bundles; a changed default (a preset, a stage's setting) changes this
    key, not the folder's name."""
    from dmap.cli.config import compose
    from dmap.evaluation.runkey import run_key

    return run_key(compose("evaluate", [f"data={args.data}", *overrides])).digest


def set_aside(folder: Path, key: str | None) -> Path:
    """Move a category folder that holds another configuration's results to ``<name>.<key[:12]>``
    beside it (replacing an earlier one of that key), so that a comparison with the run before
    (``examples/compare_runs.py``) stays possible."""
    import shutil

    target = folder.with_name(f"{folder.name}.{(key or 'unkeyed')[:12]}")
    if target.exists():
        shutil.rmtree(target)
    folder.rename(target)
    return target


def stored_key(folder: Path) -> str | None:
    """The run key of the results in a category folder (``results.json``)."""
    try:
        return json.loads((folder / "results.json").read_text()).get("run_key")
    except (OSError, ValueError):
        return None


def measured(folders: list[Path], key: str | None = None) -> bool:
    """Whether every category folder of a row holds its evaluation (``results.json``), under the run
    key ``key`` where one is given (the evaluation of the row's configuration as it is today)."""
    return all((f / "results.json").is_file() and (key is None or stored_key(f) == key) for f in folders)


KEPT_NOTE = ("Kept from the previous version of this file, not measured with the shipped image models and "
             "the defaults of this run; `--only` with its title measures it again.")
"""The line under a learned-mapping table that a run copied without having its evaluation."""
_OLD_KEPT_NOTES = ("Kept from the previous version of this file, not measured with the shipped image models of "
                   "this run; `--only` with its title measures it again.",)
"""Earlier wordings of :data:`KEPT_NOTE`, taken away like it."""


def mark_kept(table: str, title: str, folders: list[Path], key: str | None = None) -> str:
    """A copied table, with :data:`KEPT_NOTE` when it is a learned-mapping row whose folders under this
    run's key (which names the shipped bundles) hold no results of the row's configuration today
    (run key ``key``): its numbers are another bundle's or another default's. The
    ground-truth-mapping rows run no image model and are copied as they are."""
    for note in (KEPT_NOTE, *_OLD_KEPT_NOTES):
        table = table.replace("\n\n" + note, "")
    if title.startswith("Learned mapping") and not measured(folders, key):
        table += "\n\n" + KEPT_NOTE
    return table


def previous_sections(text: str) -> dict[str, str]:
    """The tables of an existing results file, ``{title: section text}`` (``### title`` to the next
    heading: a ``## `` section after a row's table is written by this script, not part of the row)."""
    body = text.split(NOTES_HEADING)[0]
    sections = {}
    for chunk in body.split("\n### ")[1:]:
        title = chunk.split("\n", 1)[0].strip()
        sections[title] = "### " + chunk.split("\n## ", 1)[0].rstrip("\n") + "\n"
    return sections


if __name__ == "__main__":
    main()
