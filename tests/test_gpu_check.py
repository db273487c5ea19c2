"""The GPU lane (benchmarks/gpu_check.py): its CPU dry run end to end and its step runner
(benchmarks/step_runner.py: failures, deadlines, --only). Its CUDA checks are tests of their own
(tests/test_cuda_parity.py, tests/test_render_gsplat.py)."""

from __future__ import annotations

import importlib.util
import json
import sys
import time
import zipfile
from dataclasses import fields
from pathlib import Path

import pytest

from splatlabel.errors import ConfigError

REPO_ROOT = Path(__file__).resolve().parents[1]
PROBE_WHEEL = "gpucheck_probe-0.1-py3-none-any.whl"
DRY_RUN_WALL_LIMIT_S = 110.0  # the dry run's own deadline below is larger: this is the CI budget


def load_gpu_check():
    """benchmarks/gpu_check.py as a module (benchmarks/ is no package)."""
    if "gpu_check" not in sys.modules:
        spec = importlib.util.spec_from_file_location("gpu_check",
                                                      REPO_ROOT / "benchmarks" / "gpu_check.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["gpu_check"] = module  # dataclasses resolve their module while defined
        spec.loader.exec_module(module)
    return sys.modules["gpu_check"]


def write_probe_wheel(folder: Path, name: str = PROBE_WHEEL) -> Path:
    """A minimal pure-Python wheel (one module) standing in for the carried gsplat wheel."""
    folder.mkdir(parents=True, exist_ok=True)
    dist, version = name.split("-")[:2]
    info = f"{dist}-{version}.dist-info"
    files = {f"{dist}.py": "VALUE = 1\n",
             f"{info}/METADATA": f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n",
             f"{info}/WHEEL": "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\n"
                              "Tag: py3-none-any\n"}
    files[f"{info}/RECORD"] = "".join(f"{path},,\n" for path in files) + f"{info}/RECORD,,\n"
    path = folder / name
    with zipfile.ZipFile(path, "w") as archive:
        for member, text in files.items():
            archive.writestr(member, text)
    return path


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory):
    """(exit status, JSON report, markdown, wall seconds) of one dry run on a synthetic sequence."""
    from splatlabel.data.synthetic import generate_sequence

    gpu_check = load_gpu_check()
    root = tmp_path_factory.mktemp("gpu_check")
    seq_dir = generate_sequence(root / "synthetic", preset="tiny", seed=0, frames=3, workers=1)
    write_probe_wheel(root / "bundle" / "wheels")
    saved_path = list(sys.path)
    start = time.perf_counter()
    try:
        rc = gpu_check.main(["--dry-run", "--out", str(root / "out"), "--work", str(root / "work"),
                             "--bundle", str(root / "bundle"), "--sequence", str(seq_dir),
                             "--deadline", "300"])
    finally:
        sys.path[:] = saved_path  # the run put its wheel folder on sys.path
    wall = time.perf_counter() - start
    report = json.loads((root / "out" / gpu_check.JSON_NAME).read_text())
    return rc, report, (root / "out" / gpu_check.MARKDOWN_NAME).read_text(), wall


def steps_by_name(report: dict) -> dict[str, dict]:
    return {step["name"]: step for step in report["steps"]}


def test_dry_run_reports_every_step_with_every_field(dry_run):
    gpu_check = load_gpu_check()
    rc, report, text, wall = dry_run
    assert rc == 0, text
    for key in ("schema", "mode", "device", "started_utc", "deadline_s", "wall_s", "finished",
                "within_deadline", "paper", "sizes", "steps"):
        assert key in report, key
    assert report["mode"] == "dry-run" and report["finished"] and report["within_deadline"]
    assert [s["name"] for s in report["steps"]] == list(gpu_check.STEP_NAMES)
    expected = {f.name for f in fields(gpu_check.StepResult)}
    for step in report["steps"]:
        assert set(step) == expected, step["name"]
        assert step["seconds"] >= 0 and step["figure"], step["name"]
        assert f"| {step['name']} | {step['status']} |" in text
    statuses = {name: s["status"] for name, s in steps_by_name(report).items()}
    assert statuses.pop("gsplat_build") == "skipped"
    assert "dry run" in steps_by_name(report)["gsplat_build"]["reason"]
    assert set(statuses.values()) == {"ok"}, {n: s["reason"] for n, s in
                                              steps_by_name(report).items() if s["reason"]}
    assert wall < DRY_RUN_WALL_LIMIT_S


def test_dry_run_figures(dry_run):
    steps = steps_by_name(dry_run[1])
    assert steps["install"]["figures"]["wheels"] == [PROBE_WHEEL]
    tests = steps["cuda_tests"]["figures"]
    assert tests["tests"] >= 1 and tests["failures"] == 0 and tests["errors"] == 0
    assert tests["skipped"] == tests["tests"]  # no GPU here
    assert {"tests/test_render_gsplat.py", "tests/test_cuda_parity.py"} <= set(tests["files"])
    speed = steps["render_speed"]["figures"]
    gpu_check = load_gpu_check()
    assert speed["backends"] == list(gpu_check.DRY_RENDER_BACKENDS)
    assert speed["gaussians"] == gpu_check.DRY_SIZES.render_gaussians
    assert speed["size"] == list(gpu_check.DRY_SIZES.render_size)
    assert set(speed["ms_forward_backward"]) == set(speed["backends"])
    assert all(ms > 0 for ms in speed["ms_forward_backward"].values())
    assert "fwd+bwd torch " in steps["render_speed"]["figure"]
    train = steps["train"]["figures"]
    assert 1 <= train["steps_done"] <= train["schedule_steps"] and train["steps_per_s"] > 0
    assert train["cut_by_budget"] == (train["steps_done"] < train["schedule_steps"])
    assert train["gaussians_end"] > 0 and train["gaussians_trace"][0][0] == 0
    extract = steps["extract"]["figures"]
    assert extract["frames"] == 3 and extract["points_s_per_frame"] > 0
    assert extract["occupancy_s_per_frame"] > 0 and extract["default_frames"] == 1
    quality = steps["quality"]["figures"]
    assert 0 <= quality["miou19"] <= 100 and 0 <= quality["augrc19"] <= 50
    assert quality["frames"] == 3 and "occupancy" in quality
    assert steps["train_cpu_ratio"]["figures"]["cpu_over_main_ratio"] > 0


def fake_context(gpu_check, tmp_path: Path, deadline_s: float = 60.0, grace_s: float = 0.2,
                 only: tuple[str, ...] = ()):
    options = gpu_check.Options(out=tmp_path / "out", dry_run=True, deadline_s=deadline_s,
                                bundle=tmp_path / "bundle", sequence=None, work=tmp_path / "work",
                                only=only, alarm_grace_s=grace_s)
    return gpu_check.make_context(options, time.perf_counter())


def fake_step(gpu_check, name: str, action, min_s: float = 0.1, max_s: float = 5.0,
              needs: tuple[str, ...] = ()):
    return gpu_check.Step(name, lambda ctx, budget: action(ctx, budget), min_s, lambda s: max_s,
                          needs)


def test_a_failing_step_never_stops_the_later_ones(tmp_path):
    gpu_check = load_gpu_check()

    def boom(ctx, budget):
        raise ValueError("broken on purpose")

    def make(ctx, budget):
        ctx.artifacts["model"] = "m"
        return "made", {"value": 1}

    def use(key):
        return lambda ctx, budget: ("used", {key: ctx.need(key)})

    steps = (fake_step(gpu_check, "first", boom), fake_step(gpu_check, "second", make),
             fake_step(gpu_check, "third", use("model")),
             fake_step(gpu_check, "fourth", use("predictions")))
    results = gpu_check.run_check(fake_context(gpu_check, tmp_path), steps)
    assert [r.status for r in results] == ["failed", "ok", "ok", "skipped"]
    assert "broken on purpose" in results[0].reason and results[2].figures == {"model": "m"}
    assert "step extract" in results[3].reason


def test_steps_are_cut_to_the_deadline(tmp_path):
    gpu_check = load_gpu_check()

    def overrun(ctx, budget):
        time.sleep(30)
        return "slept", {}

    steps = (fake_step(gpu_check, "slow", overrun, max_s=0.3),
             fake_step(gpu_check, "needs_more", lambda c, b: ("x", {}), min_s=500.0),
             fake_step(gpu_check, "quick", lambda c, b: ("fast", {"budget": b})))
    start = time.perf_counter()
    results = gpu_check.run_check(fake_context(gpu_check, tmp_path, deadline_s=20.0), steps)
    assert time.perf_counter() - start < 5.0
    assert [r.status for r in results] == ["timeout", "skipped", "ok"]
    assert results[1].reason.startswith("deadline")
    assert 0 < results[2].figures["budget"] <= 5.0


def test_only_runs_the_named_steps_and_what_they_need(tmp_path):
    gpu_check = load_gpu_check()
    assert gpu_check.selected_steps(("quality",), gpu_check.STEPS) == {
        "quality", "extract", "train", "gsplat_build", "install", "data"}
    assert gpu_check.selected_steps(("render_speed",), gpu_check.STEPS) == {
        "render_speed", "gsplat_build", "install"}
    with pytest.raises(ConfigError, match="unknown steps"):
        gpu_check.selected_steps(("nonsense",), gpu_check.STEPS)
    steps = (fake_step(gpu_check, "a", lambda c, b: ("a", {})),
             fake_step(gpu_check, "b", lambda c, b: ("b", {}), needs=("a",)),
             fake_step(gpu_check, "c", lambda c, b: ("c", {})))
    results = gpu_check.run_check(fake_context(gpu_check, tmp_path, only=("b",)), steps)
    assert [r.status for r in results] == ["ok", "ok", "skipped"]


def test_install_names_the_folder_holding_two_versions(tmp_path):
    gpu_check = load_gpu_check()
    ctx = fake_context(gpu_check, tmp_path)
    wheels = tmp_path / "bundle" / "wheels"
    write_probe_wheel(wheels)
    write_probe_wheel(wheels, "gpucheck_probe-0.2-py3-none-any.whl")
    with pytest.raises(ConfigError, match=str(wheels)):
        gpu_check.step_install(ctx, 30.0)
