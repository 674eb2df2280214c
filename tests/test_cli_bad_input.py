"""Every `mmqn` command in its bad form, run as a user runs it (a subprocess): damaged runs and
models, output paths that cannot be written or would overwrite a file, a resume that would
train nothing, and a missing optional extra. Each answer is one line on stderr naming the
input, exit status 2, no traceback, and no work done before it (issue 14)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from mmqn_cli.main import EXTRA_OF_MODULE, NEEDS_TRAIN
from training.checkpoint import save_checkpoint
from training.config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "mmqn.onnx"
RUN_STEP = 1200
# A missing package, as after `make demo` (sim and ros only): None in sys.modules makes
# `import torch` raise ModuleNotFoundError(name="torch"), exactly as an absent package does.
BLOCKING = ("import sys\nfor m in sys.argv[1].split(','):\n    sys.modules[m] = None\n"
            "from mmqn_cli.main import main\nsys.exit(main(sys.argv[2:]))\n")


def mmqn(*args: str | Path, cwd: Path = ROOT, block: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    argv = [str(a) for a in args]
    cmd = ([sys.executable, "-c", BLOCKING, ",".join(block), *argv] if block
           else [sys.executable, "-m", "mmqn_cli.main", *argv])
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def error_line(out: subprocess.CompletedProcess, command: str) -> str:
    """The one line a refused command prints (pybullet's build-time banner aside)."""
    assert out.returncode == 2, out.stdout + out.stderr
    assert "Traceback" not in out.stderr, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.strip() and not line.startswith("pybullet build time")]
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"mmqn {command}: error: "), lines[0]
    return lines[0]


def write_run(path: Path, step: int = RUN_STEP) -> Path:
    """A training run's checkpoint in the trainer's own format (training/checkpoint.py) at `step`,
    with small arrays: every check below fails before the arrays would be used."""
    config = TrainConfig(total_steps=step, hidden=(16,), replay_size=64, batch_size=32, learning_starts=32)
    rng = np.random.default_rng(0)
    save_checkpoint(path / "checkpoint", weights={"q.fc0.weight": rng.random((16, 400), dtype=np.float32)},
                    optimizer={"step": np.zeros(1)}, replay={"frames": rng.random((64, 80), dtype=np.float32)},
                    state={"step": step, "episode": 3, "rng": {"state": 0}, "torch_rng": [0],
                           "config": config.to_json()})
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("inputs")
    run = write_run(base / "run")
    truncated = write_run(base / "truncated")
    os.truncate(truncated / "checkpoint" / "weights.npz", 1000)
    garbled = write_run(base / "garbled")
    (garbled / "checkpoint" / "state.json").write_text('{"format_version": 1, "step": 12')
    bad_config = write_run(base / "bad_config")
    state = bad_config / "checkpoint" / "state.json"
    state.write_text(state.read_text().replace('"config": "{', '"config": "{{', 1))
    sweep = base / "sweep"
    write_run(sweep / "m0_s0")
    os.truncate(sweep / "m0_s0" / "checkpoint" / "replay.npz", 1000)
    random_model = base / "random.onnx"
    random_model.write_bytes(np.random.default_rng(0).bytes(4096))
    truncated_model = base / "truncated.onnx"
    truncated_model.write_bytes(SHIPPED.read_bytes()[:5000])
    model = onnx.load(str(SHIPPED))
    for prop in model.metadata_props:
        if prop.key == "mmqn.memory_frames":
            prop.value = "five"
    garbled_model = base / "garbled_metadata.onnx"
    garbled_model.write_bytes(model.SerializeToString())
    a_file = base / "a_file.txt"
    a_file.write_text("keep me\n")
    existing = base / "existing.json"
    existing.write_text("keep me\n")
    (run / "mmqn.onnx").write_text("keep me\n")   # as an earlier `mmqn export --run RUN` left it
    adapt_out = base / "adapt_out"
    adapt_out.mkdir()
    (adapt_out / "adaptation.json").write_text("keep me\n")
    return {"run": run, "truncated": truncated, "garbled": garbled, "bad_config": bad_config, "sweep": sweep,
            "random": random_model, "truncated_model": truncated_model, "garbled_model": garbled_model,
            "file": a_file, "existing": existing, "adapt_out": adapt_out, "dir": base}


# (the command line with {names} from `files`, the text its error line must hold)
DAMAGED = [
    ("export --run {truncated}", "{truncated}/checkpoint/weights.npz"),
    ("train --out {truncated} --resume", "{truncated}/checkpoint/weights.npz"),
    ("export --run {garbled}", "{garbled}/checkpoint/state.json"),
    ("train --resume --out {garbled}", "{garbled}/checkpoint/state.json"),
    ("export --run {bad_config}", "{bad_config}/checkpoint/state.json: config"),
    ("sweep --out {sweep} --memory 0 --seeds 0 --steps 2000 --no-progress", "{sweep}/m0_s0/checkpoint/replay.npz"),
    ("train --resume --out {run} --steps 1000", f"at step {RUN_STEP}"),
    ("train --resume --out {run}", f"at step {RUN_STEP}"),
    ("eval {random} --episodes 1 --steps 5", "{random}: file format"),
    ("eval {truncated_model} --episodes 1 --steps 5", "{truncated_model}: file format"),
    ("eval {garbled_model} --episodes 1 --steps 5", "{garbled_model}: metadata mmqn.memory_frames"),
    ("eval --sb3 {random} --episodes 1 --steps 5", "--sb3 {random}"),
    ("eval {random} --long-run --map-start", "--map-start with --long-run"),
    ("dock-trials --model {random} --attempts 1", "--model {random}: file format"),
    ("adapt --model {truncated_model} --steps 1000", "--model {truncated_model}: file format"),
]


@pytest.mark.parametrize(("line", "needle"), DAMAGED, ids=[d[0] for d in DAMAGED])
def test_a_damaged_input_is_one_line_naming_it(files, line, needle):
    args = [part.format(**files) for part in line.split()]
    out = mmqn(*args)
    assert needle.format(**files) in error_line(out, args[0])
    assert "attempt" not in out.stdout and "seed" not in out.stdout   # no work started


# (the command line, the text of its error line, the path that must not appear or must stay as it was)
OUTPUTS = [
    ("eval --episodes 1 --steps 50 --out /proc/x/e.json", "--out /proc/x/e.json", None),
    ("eval --episodes 1 --steps 50 --out {dir}", "expected a file path, found a directory", None),
    ("eval --episodes 1 --steps 50 --out {existing}", "--force", "{existing}"),
    ("adapt --steps 1000 --out {file}", "--out {file}: expected a directory", "{file}"),
    ("adapt --steps 1000 --out {adapt_out}", "{adapt_out}/adaptation.json: the file exists; pass --force",
     "{adapt_out}/adaptation.json"),
    ("dock-trials --attempts 1 --keep {file}", "--keep {file}: expected a directory", "{file}"),
    ("dock-trials --attempts 1 --out {existing}", "--out {existing}: the file exists; pass --force", "{existing}"),
    ("dock-trials --attempts 1 --out {file}/x.json", "--out {file}/x.json", None),
    ("export --run {run}", "--out {run}/mmqn.onnx: the file exists; pass --force", "{run}/mmqn.onnx"),
    ("export --run {run} --out {existing}", "--force", "{existing}"),
    ("train --steps 100 --out {file}/run", "--out {file}/run", None),
    ("sweep --steps 2000 --out {file}", "--out {file}: expected a directory", "{file}"),
    ("sb3 --steps 100 --out {existing}", "--out {existing}: expected a .zip file path", "{existing}"),
    ("sb3 --steps 100 --out {file}/m.zip", "--out {file}/m.zip", None),
    ("bench --only controller --out {dir}", "--out {dir}: expected a file path", None),
    ("map --out {file}", "--out {file}: expected a directory", "{file}"),
    ("demo --out {file}", "--out {file}: expected a directory", "{file}"),
]


@pytest.mark.parametrize(("line", "needle", "kept"), OUTPUTS, ids=[o[0] for o in OUTPUTS])
def test_an_output_path_is_checked_before_any_work(files, line, needle, kept):
    args = [part.format(**files) for part in line.split()]
    before = sorted(p.name for p in files["dir"].iterdir())
    out = mmqn(*args)
    assert needle.format(**files) in error_line(out, args[0])
    assert out.stdout == "", "work was done before the output path was refused"
    assert sorted(p.name for p in files["dir"].iterdir()) == before, "something was written"
    if kept is not None:
        assert Path(kept.format(**files)).read_text() == "keep me\n"


def test_an_existing_sb3_model_is_not_overwritten_without_force(files, tmp_path):
    target = tmp_path / "m.zip"
    target.write_text("keep me\n")
    assert "pass --force" in error_line(mmqn("sb3", "--steps", "100", "--out", target), "sb3")
    assert target.read_text() == "keep me\n"


@pytest.mark.parametrize("line", ["train --steps 100 --out {dir}/t", "sweep --steps 2000 --out {dir}/s",
                                  "export --run {run} --out {dir}/m.onnx", "sb3 --steps 100 --out {dir}/m.zip",
                                  "bench --out {dir}/b.json", "bench --only controller --quick --out {dir}/b.json"])
def test_a_command_needing_torch_says_which_extra_in_one_line(files, line):
    args = [part.format(**files) for part in line.split()]
    assert args[0] in NEEDS_TRAIN
    before = sorted(p.name for p in files["dir"].iterdir())
    out = mmqn(*args, block=("torch", "stable_baselines3"))
    message = error_line(out, args[0])
    assert re.search(r"needs the train extra \((torch|stable_baselines3) is not installed\)", message), message
    assert "make venv" in message
    assert sorted(p.name for p in files["dir"].iterdir()) == before, "something was made before the answer"


def test_a_sweep_on_ray_says_a_missing_ray_or_an_address_without_it_in_one_line(files):
    out_dir = files["dir"] / "ray_sweep"
    alone = mmqn("sweep", "--address", "10.0.0.5:6379", "--steps", "2000", "--out", out_dir)
    assert "--address 10.0.0.5:6379: expected only with --backend ray" in error_line(alone, "sweep")
    missing = mmqn("sweep", "--backend", "ray", "--steps", "2000", "--out", out_dir, block=("ray",))
    message = error_line(missing, "sweep")
    assert "needs the cluster extra (ray is not installed)" in message and "make venv" in message, message
    assert not out_dir.exists(), "something was made before the answer"


# The extras `make demo` leaves out: torch and Stable-Baselines3 (matplotlib, tqdm: in sim too), and ray.
NOT_IN_DEMO = tuple(m for m, extra in EXTRA_OF_MODULE.items() if extra in ("train", "cluster"))


def test_eval_runs_without_the_train_extra(tmp_path):
    out = mmqn("eval", SHIPPED, "--episodes", "1", "--steps", "5", "--families", "rooms",
               "--out", tmp_path / "e.json", block=NOT_IN_DEMO)
    assert out.returncode == 0, out.stderr
    assert "mmqn (memory 5)" in out.stdout and (tmp_path / "e.json").is_file()
    long = mmqn("eval", SHIPPED, "--long-run", "--steps", "5", "--maps-per-family", "1", "--families", "rooms",
                block=NOT_IN_DEMO)
    assert long.returncode == 0 and "worst map" in long.stdout, long.stderr


def test_eval_as_driven_runs_each_policy_only_as_the_controller_drives_it(tmp_path):
    out = mmqn("eval", SHIPPED, "--as-driven", "--no-baselines", "--episodes", "1", "--steps", "5",
               "--families", "rooms", "--map-start", "--out", tmp_path / "e.json")
    assert out.returncode == 0, out.stderr
    rows = json.loads((tmp_path / "e.json").read_text())
    assert [(r["policy"], r["shield"]) for r in rows] == [("mmqn (memory 5)", True)]


def test_the_other_commands_import_no_train_extra():
    """What the commands outside NEEDS_TRAIN import when they run (their lazy imports too)
    loads after `make demo`: a torch import added to one of these chains fails here."""
    lazy = {"eval": ["training.eval_policies"], "adapt": ["training.adaptation"],
            "dock-trials": ["hil_sim.standin.dock_trials"], "map": ["hil_sim.world.map_render"],
            "demo": ["mmqn_cli.demo", "hil_sim.standin.launch", "hil_sim.standin.baseline"],
            "hil": ["mmqn_cli.hil", "hil_sim.standin.node"], "run": ["mmqn_cli.run", "controller.ros.spin"]}
    from mmqn_cli.main import COMMANDS

    assert set(lazy) | set(NEEDS_TRAIN) == set(COMMANDS)
    modules = [COMMANDS[c][0] for c in lazy] + [m for ms in lazy.values() for m in ms]
    code = ("import importlib, sys\n"
            f"for m in {NOT_IN_DEMO!r}:\n    sys.modules[m] = None\n"
            f"for m in {modules!r}:\n    importlib.import_module(m)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr


def test_every_extra_module_maps_to_its_pyproject_extra():
    """EXTRA_OF_MODULE names, for each package of the sim, ros, train and cluster extras, the module
    it installs: a package added to an extra without a line there would give a traceback again."""
    tomllib = pytest.importorskip("tomllib")   # Python >= 3.11
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for extra in ("sim", "ros", "train", "cluster"):
        for requirement in extras[extra]:
            dist = re.split(r"[\s\[;<>=!~]", requirement, maxsplit=1)[0].lower()
            module = {"mcap-ros2-support": "mcap_ros2"}.get(dist, dist.removeprefix("ros-jazzy-").replace("-", "_"))
            assert module in EXTRA_OF_MODULE, f"{requirement} ({extra}): no entry for {module}"
            assert extra in [e for e, reqs in extras.items() if any(r.lower().startswith(dist) for r in reqs)]
            assert EXTRA_OF_MODULE[module] in extras and any(
                r.lower().startswith(dist) for r in extras[EXTRA_OF_MODULE[module]]), module


def test_train_calls_the_step_count_steps_as_every_command_does():
    out = mmqn("train", "--help")
    assert out.returncode == 0 and "--steps" in out.stdout and "--total-steps" not in out.stdout
    assert "unrecognized arguments: --total-steps" in mmqn("train", "--total-steps", "5").stderr
