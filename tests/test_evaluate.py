"""dmap-evaluate as a product: scoring at a fine resolution, the run key, per-sample records, resume,
shards, bad samples, the report, and interrupting the console scripts.

Most tests run the evaluation in-process on the synthetic test fixture with a cheap configuration
(the ground-truth mapping, the nearest-neighbour fill, no refinement): its metrics are not trivial
(CD 0.1-0.2 cm) and a sample costs a few seconds, most of it the scoring.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import script

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"
CHEAP = ["garment_prior=nearest_fill", "experiment=ground_truth_mapping", "body_refiner=none", "garment_refiner=none"]
"""A configuration with non-trivial metrics that needs no network."""
TWO = "categories=[skirt,shirt]"
"""The samples of the runs that are compared with the reference run."""


def compose_evaluate(out: Path, *overrides: str, data: Path = FIXTURE, base: tuple[str, ...] = tuple(CHEAP)):
    from dmap.cli.config import compose

    return compose("evaluate", [f"data={data}", "split=all", f"output_dir={out}", *base, *overrides])


def evaluate(out: Path, *overrides: str, data: Path = FIXTURE) -> Path:
    """``dmap-evaluate`` in this process (``dmap.cli.evaluate.run`` on the composed config)."""
    from dmap.cli.evaluate import run

    return run(compose_evaluate(out, *overrides, data=data), [*CHEAP, *overrides])


def metrics_of(folder: Path) -> dict:
    return {p.stem: json.loads(p.read_text())["metrics"] for p in sorted((folder / "samples").glob("*.json"))}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """One whole run of two fixture samples, shared read-only."""
    return evaluate(tmp_path_factory.mktemp("reference") / "out", TWO)


# ------------------------------------------------------------------------------------- scoring
def test_fine_camera_pixels_are_at_most_2_mm():
    from dmap.evaluation.scoring import fine_camera
    from dmap.geometry.camera import OrthographicCamera, PerspectiveCamera

    v = np.array([[-0.4, 0.2, -0.1], [0.4, 1.4, 0.2], [0.0, 0.8, 0.0]])
    ortho = OrthographicCamera(height=128, width=96, extent=1.2, center=(0.0, 0.8))
    fine = fine_camera(ortho, v, 0.002)
    k = fine.width // ortho.width
    assert (fine.height, fine.width) == (128 * k, 96 * k) and fine.extent == ortho.extent
    assert fine.pixel_size <= 0.002 < ortho.extent / (96 * (k - 1))  # the smallest factor that resolves 2 mm
    persp = PerspectiveCamera(height=64, width=64, focal=80.0, center=(0.0, 0.8), z_front=3.0, z_back=-3.0)
    fine = fine_camera(persp, v, 0.002)
    depths = np.concatenate([persp.depth_of(v, view) for view in ("front", "back")])
    assert np.all(fine.metres_per_pixel(depths) <= 0.002) and fine.focal / persp.focal == fine.width / 64
    assert not np.all(persp.metres_per_pixel(depths) * 64 / (fine.width - 64) <= 0.002)


def test_fine_iou_resolves_a_shift_the_coarse_renders_blur():
    from dmap.evaluation.scoring import score, silhouettes
    from dmap.render.observations import render_observations
    from dmap.synth.dataset import load_sample

    truth = load_sample(FIXTURE / "skirt" / "000000.npz")  # 64^2 renders: 1.5 cm pixels
    g = truth.garment
    assert np.array_equal(silhouettes(truth.camera, truth.garment_vertices, g.mesh_faces),
                          render_observations(truth.camera, truth.garment_vertices, g.mesh_faces, g.panel_uv[g.faces],
                                              g.face_side, shade=False).garment_silhouette)
    same = score(truth.garment_mesh(truth.garment_vertices), truth, 0.002)
    assert same["iou"] == same["iou_fine"] == 1.0 and same["chamfer_cm"] < 1e-6
    shift = score(truth.garment_mesh(truth.garment_vertices + np.float32([0.003, 0.0, 0.0])), truth, 0.002)
    # a 3 mm shift: the fine renders see bands of about 2 pixels on each side of the garment
    assert 0.97 < shift["iou_fine"] < 0.998
    assert "iou_fine" not in score(truth.garment_mesh(truth.garment_vertices), truth)  # dmap-reconstruct's keys


def test_a_garment_made_in_the_camera_of_an_estimated_body_is_scored_in_the_samples_frame():
    from types import SimpleNamespace

    from dmap.evaluation.scoring import image_aligned, score
    from dmap.geometry.camera import OrthographicCamera
    from dmap.synth.dataset import load_sample

    truth = load_sample(FIXTURE / "shirt" / "000000.npz")
    cam = truth.camera
    # the same picture in a world 1.3 times larger, shifted sideways and 40 cm deeper: what a body
    # fit that guessed the size and placed the body anywhere along the view axis reconstructs; the
    # depth of the whole garment, which an orthographic image does not show, comes from the truth
    k, shift = 1.3, np.array([0.2, -0.1, -0.4])
    other = OrthographicCamera(height=cam.height, width=cam.width, extent=cam.extent * k,
                               center=(cam.center[0] * k + shift[0], cam.center[1] * k + shift[1]),
                               z_front=cam.z_front, z_back=cam.z_back)

    def elsewhere(points):
        return (points * k + shift).astype(np.float32)

    body = SimpleNamespace(camera=other)
    garment = truth.garment_mesh(elsewhere(truth.garment_vertices))
    moved, aligned = image_aligned(garment.vertices, body, truth, garment.mesh_faces)
    assert aligned and np.abs(moved - truth.garment_vertices).max() < 1e-4
    m = score(garment, truth, body=body)
    assert m["image_aligned"] == 1.0 and m["chamfer_cm"] < 1e-3 and m["iou"] == 1.0
    assert score(garment, truth)["chamfer_cm"] > 5  # unaligned it lies elsewhere
    assert "image_aligned" not in score(truth.garment_mesh(truth.garment_vertices), truth, body=SimpleNamespace(camera=cam))
    # the sample's own camera: nothing moves, whatever the body
    same = SimpleNamespace(camera=cam)
    assert image_aligned(truth.garment_vertices, same, truth)[1] is False


def test_descriptors_of_a_sample():
    from dmap.evaluation.scoring import describe
    from dmap.synth.dataset import load_sample

    s = load_sample(FIXTURE / "trousers" / "000000.npz")
    d = describe(s)
    assert d["motion"] == s.info["motion"] and d["view_deg"] == pytest.approx(np.degrees(s.view_angle))
    assert 0.3 < d["looseness_cm"] < 10 and d["pose_deg"] >= 0
    assert describe(object()) == {"looseness_cm": None, "view_deg": None, "pose_deg": None, "motion": None}


# ------------------------------------------------------------------------------------- run key
def test_run_key_follows_the_reconstruction_and_the_weights_content(tmp_path):
    from dmap.evaluation.runkey import run_key
    from dmap.export.bundle import SHIPPED
    from dmap.registry import resolve_asset

    base = run_key(compose_evaluate(tmp_path / "a", data=tmp_path))
    # what chooses the samples, the shard or the output, and the thread count, leave it alone
    same = run_key(compose_evaluate(tmp_path / "b", "split=test", "per_category=2", "shard=1", "num_shards=3",
                                    "garment_prior.threads=1", "title=x", "report_only=true"))
    assert same.digest == base.digest
    assert run_key(compose_evaluate(tmp_path / "a", "pipeline.uv_cell_rule=linear")).digest != base.digest
    assert run_key(compose_evaluate(tmp_path / "a", "seed=1")).digest != base.digest
    # the mapping network by content: a copy elsewhere keeps the key, a changed file changes it
    weights = tmp_path / "back_normals"
    shutil.copytree(resolve_asset(f"{SHIPPED['image_models']}/back_normals"), weights)
    shipped = run_key(compose_evaluate(tmp_path / "a", base=()))
    assert shipped.weights["back_normal_model.weights"]["sha256"] is not None
    moved = run_key(compose_evaluate(tmp_path / "a", f"back_normal_model.weights={weights}", base=()))
    assert moved.digest == shipped.digest
    config = weights / "config.json"
    config.write_text(config.read_text() + " ")
    changed = run_key(compose_evaluate(tmp_path / "a", f"back_normal_model.weights={weights}", base=()))
    assert changed.digest != shipped.digest


# ------------------------------------------------------------------------------------- runs
def test_a_run_writes_records_a_table_with_spread_and_plots(reference):
    from dmap.evaluation.report import CSV_COLUMNS
    from dmap.evaluation.scoring import METRICS

    names = sorted(p.name for p in reference.iterdir())
    assert names == ["plots", "results.json", "results.md", "run.json", "samples", "samples.csv"]
    assert sorted(p.name for p in (reference / "samples").iterdir()) == ["shirt_000000.json", "skirt_000000.json"]
    run = json.loads((reference / "run.json").read_text())
    record = json.loads((reference / "samples" / "skirt_000000.json").read_text())
    assert record["run_key"] == run["run_key"] and record["status"] == "ok" and set(record["metrics"]) == set(METRICS)
    assert 0.0 < record["metrics"]["chamfer_cm"] < 1.0 and 0.9 < record["metrics"]["iou_fine"] < 1.0
    lines = (reference / "samples.csv").read_text().splitlines()
    assert tuple(lines[0].split(",")) == CSV_COLUMNS and len(lines) == 3
    results = json.loads((reference / "results.json").read_text())
    assert results["counts"] == {"chosen": 2, "ok": 2, "unreadable": 0, "failed": 0, "missing": 0}
    assert [s["category"] for s in results["samples"]] == ["skirt", "shirt"]
    spread = results["statistics"]["all"]["chamfer_cm"]
    assert spread["q25"] <= spread["median"] <= spread["q75"] and spread["ci95"][0] <= spread["median"] <= spread["ci95"][1]
    assert results["statistics"]["skirt"]["chamfer_cm"]["ci95"] is None  # one sample has no interval
    table = (reference / "results.md").read_text()
    assert "| IoU fine (%) |" in table and "| metric | median | 95% interval of the median | mean | IQR |" in table
    assert f"Run key `{run['run_key'][:12]}`" in table and "2 samples chosen: 2 scored" in table
    for name in ("metrics_by_category.png", "error_vs_looseness.png", "error_vs_pose.png"):
        assert (reference / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_refined_run_scores_its_prior_as_the_run_without_refinement(reference, tmp_path):
    from dmap.evaluation.scoring import METRICS

    base = tuple(o for o in CHEAP if not o.startswith("garment_refiner="))  # the default garment refiner
    cfg = compose_evaluate(tmp_path / "refined", "categories=[shirt]", "garment_refiner.ndf.iterations=3",
                           "garment_refiner.vertices.iterations=2", base=base)
    from dmap.cli.evaluate import run

    out = run(cfg, [*base, "categories=[shirt]"])
    record = json.loads((out / "samples" / "shirt_000000.json").read_text())
    assert set(record["prior"]["metrics"]) == set(METRICS) and 0 < record["prior"]["seconds"] < record["seconds"]
    assert record["prior"]["metrics"] == metrics_of(reference)["shirt_000000"]  # the same prior, no refinement
    assert record["metrics"] != record["prior"]["metrics"]
    prior = json.loads((out / "prior" / "results.json").read_text())
    assert prior["config"]["stage"] == "garment_prior" and prior["samples"][0]["chamfer_cm"] == record["prior"]["metrics"]["chamfer_cm"]
    assert "before refinement" in (out / "prior" / "results.md").read_text()
    assert not (reference / "prior").exists()  # nothing to add when no refiner changed the garment


def test_the_same_command_twice_gives_the_same_metrics(reference, tmp_path):
    again = evaluate(tmp_path / "again", TWO)
    assert metrics_of(again) == metrics_of(reference)  # exactly
    assert (again / "results.md").read_text() == (reference / "results.md").read_text()


def test_two_shards_give_the_table_of_one_run(reference, tmp_path):
    out = tmp_path / "sharded"
    evaluate(out, TWO, "shard=1", "num_shards=2")
    assert sorted(p.stem for p in (out / "samples").glob("*.json")) == ["shirt_000000"]
    assert not (out / "results.md").exists()  # the other shard has not finished
    evaluate(out, TWO, "report_only=true")  # the report of what there is
    partial = (out / "results.md").read_text()
    assert "2 samples chosen: 1 scored, 0 unreadable, 0 failed, 1 without a result yet" in partial
    assert "| skirt/000000 | missing | no result yet" in partial
    evaluate(out, TWO, "shard=0", "num_shards=2")
    assert (out / "results.md").read_text() == (reference / "results.md").read_text()
    assert metrics_of(out) == metrics_of(reference)


class InterruptingPipeline:
    """Test double: the real pipeline, interrupted (as by Ctrl-C) when it starts its n-th sample."""

    runs: list[str] = []

    def __init__(self, pipeline, interrupt_at: int | None):
        self.pipeline, self.interrupt_at = pipeline, interrupt_at

    def run(self, context):
        InterruptingPipeline.runs.append(context.ground_truth.category)
        if len(InterruptingPipeline.runs) == self.interrupt_at:
            raise KeyboardInterrupt
        return self.pipeline.run(context)


def test_an_interrupted_run_resumes_with_the_rest(reference, tmp_path, monkeypatch):
    from dmap.pipeline import Pipeline

    real = Pipeline.from_config
    interrupt_at = [2]
    monkeypatch.setattr(Pipeline, "from_config",
                        classmethod(lambda cls, cfg, reg: InterruptingPipeline(real(cfg, reg), interrupt_at[0])))
    InterruptingPipeline.runs = []
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        evaluate(out, TWO)
    assert sorted(p.name for p in (out / "samples").iterdir()) == ["skirt_000000.json"]  # whole records only
    assert not (out / "results.md").exists()
    InterruptingPipeline.runs, interrupt_at[0] = [], None
    evaluate(out, TWO)
    assert InterruptingPipeline.runs == ["shirt"]  # only the rest
    assert (out / "results.md").read_text() == (reference / "results.md").read_text()
    InterruptingPipeline.runs = []
    evaluate(out, TWO)  # all done: nothing is reconstructed again
    assert InterruptingPipeline.runs == []


def test_results_of_another_run_key_are_refused_or_discarded(reference, tmp_path, capsys):
    from dmap.errors import ConfigError

    out = tmp_path / "out"
    shutil.copytree(reference, out)
    old = json.loads((out / "run.json").read_text())["run_key"]
    with pytest.raises(ConfigError) as err:
        evaluate(out, "pipeline.uv_cell_rule=linear", "categories=[skirt]")  # refused before any work
    message = str(err.value)
    assert old[:12] in message and "pipeline.uv_cell_rule" in message and "overwrite=true" in message
    new = message.split("this run's key is ")[1][:12]
    assert new != old[:12] and len(message.splitlines()) == 1
    assert metrics_of(out) == metrics_of(reference)  # untouched
    evaluate(out, "pipeline.uv_cell_rule=linear", "categories=[skirt]", "overwrite=true")
    assert json.loads((out / "run.json").read_text())["run_key"].startswith(new)
    assert sorted(p.stem for p in (out / "samples").iterdir()) == ["skirt_000000"]


def test_bad_samples_are_reported_skipped_and_counted(tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(FIXTURE, data)
    (data / "trousers" / "000000.npz").write_bytes(b"not a zip file")  # corrupt
    arrays = dict(np.load(data / "shirt" / "000000.npz"))
    arrays["format_version"] = np.int64(99)  # another format version
    np.savez(data / "shirt" / "000000.npz", **arrays)
    out = evaluate(tmp_path / "out", "categories=[skirt,trousers,shirt]", data=data)
    err = capsys.readouterr().err
    assert "trousers/000000: unreadable, skipped: cannot read" in err and "has sample format 99" in err
    results = json.loads((out / "results.json").read_text())
    assert results["counts"] == {"chosen": 3, "ok": 1, "unreadable": 2, "failed": 0, "missing": 0}
    table = (out / "results.md").read_text()
    assert "3 samples chosen: 1 scored, 2 unreadable" in table and "| shirt/000000 | unreadable |" in table
    csv = (out / "samples.csv").read_text()
    assert "trousers,0,unreadable," in csv and "skirt,0,ok," in csv
    evaluate(tmp_path / "out", "categories=[skirt,trousers,shirt]", data=data)  # unchanged files are not retried
    assert "1 evaluated" not in capsys.readouterr().err


def test_a_folder_of_only_bad_samples_fails_with_one_line(tmp_path):
    from dmap.errors import InputError

    data = tmp_path / "data"
    (data / "skirt").mkdir(parents=True)
    (data / "skirt" / "000000.npz").write_bytes(b"broken")
    with pytest.raises(InputError, match=r"none of the 1 chosen samples could be scored \(cannot read"):
        evaluate(tmp_path / "out", data=data)
    (data / "shirt").mkdir()
    with pytest.raises(InputError, match="no samples in .* for split 'all' and categories shirt"):
        evaluate(tmp_path / "out2", "categories=[shirt]", data=data)
    with pytest.raises(InputError, match="no samples in .*skirt: it is not a dataset folder of a known format"):
        evaluate(tmp_path / "out2", data=data / "skirt")
    assert not (tmp_path / "out2").exists()


class FlatFolderSource:
    """Test double of another dataset format: ``<root>/<category>-<index>.npz`` (synthetic samples inside)."""

    name = "flat-test-double"

    def accepts(self, root):
        return any(root.glob("*-*.npz"))

    def refs(self, root, split, categories):
        from dmap.evaluation.samples import SampleRef
        from dmap.synth.dataset import load_sample

        out = []
        for p in sorted(root.glob("*-*.npz")):
            category, index = p.stem.rsplit("-", 1)
            if categories is None or category in categories:
                out.append(SampleRef(category, int(index), p, lambda p=p: load_sample(p)))
        return out


def test_another_sample_source_plugs_in(tmp_path, monkeypatch):
    from dmap.evaluation import samples

    monkeypatch.setattr(samples, "_SOURCES", list(samples._SOURCES))
    samples.register_source(FlatFolderSource())
    with pytest.raises(ValueError, match="registered"):
        samples.register_source(FlatFolderSource())
    data = tmp_path / "flat"
    data.mkdir()
    shutil.copy(FIXTURE / "skirt" / "000000.npz", data / "skirt-7.npz")
    out = evaluate(tmp_path / "out", data=data)
    assert sorted(p.name for p in (out / "samples").iterdir()) == ["skirt_000007.json"]
    assert json.loads((out / "results.json").read_text())["counts"]["ok"] == 1


def test_statistics_are_seeded():
    from dmap.evaluation.report import statistics

    x = [0.9, 1.1, 1.3, 0.7, 2.0, 1.0, 1.2]
    a, b = statistics(x, seed=5), statistics(x, seed=5)
    assert a == b and a["median"] == 1.1 and a["ci95"][0] <= 1.1 <= a["ci95"][1] and a["ci95"][0] < a["ci95"][1]
    assert statistics([], 0)["median"] is None and statistics([1.0], 0)["ci95"] is None


# ------------------------------------------------------------------------------------- parallel
def test_joblib_launcher_two_workers_give_the_table_of_one_run(reference, tmp_path, cli_env):
    """The one end-to-end test: ``-m hydra/launcher=joblib`` with two shards at once."""
    out = tmp_path / "out"
    run = subprocess.run([script("dmap-evaluate"), "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                          f"data={FIXTURE}", "split=all", f"output_dir={out}", *CHEAP, TWO, "shard=0,1", "num_shards=2",
                          f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (out / "results.md").read_text() == (reference / "results.md").read_text()
    assert metrics_of(out) == metrics_of(reference)
    assert "shard 0 of 2" in run.stderr and "shard 1 of 2" in run.stderr


def test_the_slurm_launcher_config_composes():
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    from dmap.cli.config import compose

    cfg = compose("evaluate", [f"data={FIXTURE}", "hydra/launcher=slurm", "hydra.launcher.partition=cpu"])
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher") and launcher.partition == "cpu"
    assert launcher.cpus_per_task == 2 and launcher.timeout_min == 240


@pytest.mark.slow
def test_submitit_local_launcher_runs_the_shards(reference, tmp_path, cli_env):
    """The submitit launcher's local executor: the path a SLURM run takes, without a cluster."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    out = tmp_path / "out"
    run = subprocess.run([script("dmap-evaluate"), "-m", "hydra/launcher=submitit_local", f"data={FIXTURE}", "split=all",
                          f"output_dir={out}", *CHEAP, TWO, "shard=0,1", "num_shards=2", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (out / "results.md").read_text() == (reference / "results.md").read_text()


# ------------------------------------------------------------------------------------- interrupts
def _processes() -> dict[int, tuple[int, str, str]]:
    """``{pid: (parent pid, state, command line)}`` from /proc."""
    table = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        table[int(entry)] = (int(stat[1]), stat[0], cmdline)
    return table


def _descendants(pid: int) -> list[int]:
    table, out, todo = _processes(), [], [pid]
    while todo:
        parent = todo.pop()
        children = [p for p, (pp, _, _) in table.items() if pp == parent]
        out += children
        todo += children
    return out


def _living(pids: list[int]) -> list[str]:
    table = _processes()
    return [f"{p} {table[p][2][:100]}" for p in pids if p in table and table[p][1] != "Z"]


def _interrupt_and_check(cmd: list[str], env: dict, cwd: Path, workers: str, count: int, sig: int, group: bool) -> None:
    """Start ``cmd``, wait for ``count`` descendants whose command line has ``workers``, send ``sig``
    (to the process group: Ctrl-C in a terminal), and check that nothing it started survives it."""
    log = cwd / "stderr.txt"  # a file, not a pipe: a surviving worker would hold a pipe open
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=log.open("w"),
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    started: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            table = _processes()
            if sum(workers in table.get(p, (0, "", ""))[2] for p in _descendants(proc.pid)) >= count:
                break
            time.sleep(0.2)
        started = _descendants(proc.pid)
        assert proc.poll() is None and len(started) >= count, "the workers did not start"
        time.sleep(1.0)  # the workers are busy importing or working
        started = _descendants(proc.pid)
        os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
        proc.wait(timeout=60)
        deadline = time.monotonic() + 10
        while _living(started) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _living(started), _living(started)
        err = log.read_text()
        assert proc.returncode == 130 and "dmap: error: interrupted" in err, err[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in _living(started + _descendants(proc.pid)):  # what a failure left behind
            os.kill(int(pid.split()[0]), signal.SIGKILL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig,group", [(signal.SIGTERM, False), (signal.SIGINT, True)], ids=["sigterm", "ctrl-c"])
def test_interrupting_dmap_synth_leaves_no_worker(tmp_path, cli_env, sig, group):
    cmd = [script("dmap-synth"), f"out_dir={tmp_path / 'data'}", "categories=[skirt]", "count=4", "workers=2",
           "body_resolution=low", "motion_frames=30", "min_frame=10", "edge_length=0.03", "target_vertices=0"]
    _interrupt_and_check(cmd, cli_env, tmp_path, "multiprocessing.spawn", 2, sig, group)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process groups")
def test_ctrl_c_stops_a_single_worker_dmap_synth(tmp_path, cli_env):
    """workers=1 drapes in the parent process, which must keep its Ctrl-C (a pool worker ignores it)."""
    cmd = [script("dmap-synth"), f"out_dir={tmp_path / 'data'}", "categories=[skirt]", "count=2", "workers=1",
           "body_resolution=low", "motion_frames=30", "min_frame=10", "edge_length=0.03", "target_vertices=0"]
    log = tmp_path / "stderr.txt"
    proc = subprocess.Popen(cmd, env=cli_env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=log.open("w"),
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while "0/2" not in log.read_text() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)  # the progress bar is up: the first drape is under way
        assert proc.poll() is None, log.read_text()[-2000:]
        time.sleep(4.0)  # past the set-up, into the drape (~25 s a sample here)
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=180)  # 6 s alone; over 60 s once on a 2-core machine busy with two evaluations
        assert proc.returncode == 130 and "dmap: error: interrupted" in log.read_text()
        assert not list((tmp_path / "data").rglob("*.npz"))  # no half-written sample
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_to_dmap_evaluate_leaves_no_worker(tmp_path, cli_env):
    cmd = [script("dmap-evaluate"), "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"data={FIXTURE}",
           "split=all", f"output_dir={tmp_path / 'out'}", "garment_prior=oracle", "shard=0,1", "num_shards=2",
           f"hydra.sweep.dir={tmp_path / 'sweep'}"]
    _interrupt_and_check(cmd, cli_env, tmp_path, "loky", 2, signal.SIGTERM, False)
