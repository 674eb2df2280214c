"""The paper's Figure 6: average reward per episode against steps, per memory size.

`run_sweep` trains every (memory size, seed) pair here (resuming any run left unfinished;
training/sweep_ray.py runs the same trials as Ray tasks) and
`plot_figure6` draws the mean over seeds with a 95% confidence band: left every memory
size, middle memory 0 against 5, as the paper's two panels; right, where the runs were
measured (training/sweep_coverage.py), each memory size's coverage on validation maps beside
its final average reward.
"""

from __future__ import annotations

import contextlib
import csv
import json
import signal
import threading
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from controller.validation import write_atomic
from training.config import TrainConfig
from training.sweep_coverage import CoverageSpec, measure, measured, summarise_coverage

if TYPE_CHECKING:   # training.train imports torch: only a trial's run needs it
    from training.train import TrainResult


def run_dir(out: Path, memory: int, seed: int) -> Path:
    return out / f"m{memory}_s{seed}"


@dataclass(frozen=True)
class Trial:
    """One (memory size, seed) run of a sweep: its config and the directory it trains into."""
    memory: int
    seed: int
    config: TrainConfig
    run: Path

    @property
    def name(self) -> str:
        return self.run.name


def sweep_trials(base: TrainConfig, memories: list[int], seeds: list[int], out: Path) -> list[Trial]:
    """Every trial of the sweep, in the order the local backend trains them (memory-major)."""
    return [Trial(memory, seed, replace(base, memory_frames=memory, seed=seed), run_dir(out, memory, seed))
            for memory in memories for seed in seeds]


def has_checkpoint(run: Path) -> bool:
    return (run / "checkpoint" / "state.json").is_file()


def finished(run: Path, total_steps: int) -> bool:
    state = run / "checkpoint" / "state.json"
    return state.is_file() and int(json.loads(state.read_text())["step"]) >= total_steps


def trial_done(trial: Trial, coverage: CoverageSpec | None) -> bool:
    """Trained to its total steps and, where the sweep measures coverage, measured."""
    return finished(trial.run, trial.config.total_steps) and (coverage is None or
                                                              measured(trial.run, coverage) is not None)


def run_trial(trial: Trial, progress: bool = True, train_fn: Callable[..., TrainResult] | None = None
              ) -> TrainResult | None:
    """Train one trial into its run directory; None if it had already finished. Whether to
    resume is decided here, when the trial starts, not when it was queued: a trial retried
    after its worker died resumes from the checkpoint the lost attempt left."""
    if finished(trial.run, trial.config.total_steps):
        return None
    if train_fn is None:
        from training.train import train as train_fn
    return train_fn(trial.config, trial.run, resume=has_checkpoint(trial.run), progress=progress)


def finish_trial(trial: Trial, coverage: CoverageSpec | None, progress: bool = True,
                 train_fn: Callable[..., TrainResult] | None = None) -> TrainResult | None:
    """run_trial, then, once the run has all its steps, its coverage where the sweep measures it
    and it is not measured yet (a sweep resumed with coverage measures the runs it finished
    without)."""
    result = run_trial(trial, progress, train_fn)
    interrupted = result is not None and result.interrupted
    if coverage is not None and not interrupted and not trial_done(trial, coverage):
        measure(trial.run, coverage, commit_turns=trial.config.turn_commitment)
    return result


def finished_line(name: str, result: dict) -> str:
    """What a sweep says of a trial it has finished (both backends): its steps and training
    seconds, where it resumed from, and its validation coverage where measured."""
    retried = f", attempt {result['attempt']}" if result.get("attempt", 1) > 1 else ""
    coverage = "" if result.get("coverage") is None else f"; validation coverage {result['coverage']:.1%}"
    if result["started_at"] >= result["steps"]:
        return f"{name}: had trained its {result['steps']} steps before{retried}{coverage}"
    resumed = f", resumed from step {result['started_at']}" if result["started_at"] else ""
    return f"{name}: finished, {result['steps']} steps ({result['seconds']:.0f} s{resumed}{retried}){coverage}"


@contextlib.contextmanager
def sigterm_as_ctrl_c() -> Iterator[None]:
    """While a sweep runs, SIGTERM (`kill`, a scheduler's stop) is a Ctrl-C: it raises
    KeyboardInterrupt, and a run training then stops and saves as on a Ctrl-C (train()'s own
    handler takes both while it trains). A sweep started in the background from a script, where
    SIGINT is ignored, can so be stopped cleanly. Only in the main thread, where handlers live."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_sweep(base: TrainConfig, memories: list[int], seeds: list[int], out: Path, progress: bool = True,
              coverage: CoverageSpec | None = None, say: Callable[[str], None] = print) -> None:
    """The local backend: every trial here, one after the other. A Ctrl-C or SIGTERM stops the
    trial it lands in (which saves its checkpoint, training/train.py) and the sweep with it: the
    next sweep skips the finished trials and resumes that one."""
    with sigterm_as_ctrl_c():
        for trial in sweep_trials(base, memories, seeds, out):
            result = finish_trial(trial, coverage, progress)
            if result is not None and result.interrupted:
                raise KeyboardInterrupt
            if result is not None:   # a trial finished before says nothing, as on Ray
                figures = measured(trial.run, coverage) if coverage is not None else None
                say(finished_line(trial.name, {"steps": result.steps, "started_at": result.started_at,
                                               "seconds": result.seconds,
                                               "coverage": None if figures is None else figures["coverage"]}))


def episode_curve(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """(step at each episode's end, average reward per step of that episode)."""
    with open(run / "progress.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([int(r["step"]) for r in rows], dtype=float)
    reward = np.array([float(r["episode_reward"]) / max(int(r["episode_length"]), 1) for r in rows])
    return steps, reward


def binned(steps: np.ndarray, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of the episodes ending in each bin; NaN for an empty bin."""
    index = np.digitize(steps, edges) - 1
    return np.array([values[index == k].mean() if np.any(index == k) else np.nan for k in range(len(edges) - 1)])


def summarise(out: Path, memories: list[int], seeds: list[int], total_steps: int, bins: int | None = None,
              coverage: CoverageSpec | None = None) -> dict:
    # Episodes are 1,000 steps: bins of at least 2,000 steps hold two or more episodes each.
    bins = bins or max(4, min(20, total_steps // 2_000))
    edges = np.linspace(0, total_steps, bins + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    summary: dict = {"steps": centres.tolist(), "seeds": seeds, "memory": {}}
    for memory in memories:
        curves = [binned(*episode_curve(run_dir(out, memory, s)), edges) for s in seeds
                  if (run_dir(out, memory, s) / "progress.csv").is_file()]
        if not curves:
            continue
        stack = np.vstack(curves)
        n = np.sum(np.isfinite(stack), axis=0)
        with warnings.catch_warnings():  # a bin before any episode ended is NaN, and stays NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(stack, axis=0)
            sem = (np.nanstd(stack, axis=0, ddof=1) / np.sqrt(np.maximum(n, 1)) if len(curves) > 1
                   else np.zeros_like(mean))
        half = 1.96 * np.nan_to_num(sem)
        last = slice(int(bins * 0.75), bins)   # the last quarter: where the curves have settled
        summary["memory"][str(memory)] = {"runs": len(curves), "mean": mean.tolist(), "ci95": half.tolist(),
                                          "final_mean": float(np.nanmean(mean[last])),
                                          "final_ci95": float(np.nanmean(half[last]))}
        if coverage is not None:   # None where no run of this size is measured yet
            summary["memory"][str(memory)]["validation"] = summarise_coverage(
                [run_dir(out, memory, s) for s in seeds], coverage)
    return summary


def seeds_text(runs: int) -> str:
    return "one seed" if runs == 1 else f"{runs} seeds"


def final_table(summary: dict) -> list[str]:
    """What `mmqn sweep` prints: per memory size the runs and the final average reward per step
    with its 95% CI over seeds; one seed has no spread, and its line says so (not "± 0.000")."""
    lines = [f"{'memory':>6} {'runs':>4} {'final avg reward/step':>22}  (mean of the last quarter, 95% CI over seeds)"]
    for memory, data in summary["memory"].items():
        spread = f"± {data['final_ci95']:.3f}" if data["runs"] > 1 else "(one seed: no spread)"
        lines.append(f"{memory:>6} {data['runs']:>4} {data['final_mean']:>12.3f} {spread}")
    measured_sizes = [(m, d["validation"]) for m, d in summary["memory"].items() if d.get("validation")]
    if measured_sizes:
        spec = measured_sizes[0][1]["spec"]
        lines.append(f"validation coverage (shield on; {spec['episodes']} episodes x {spec['steps']} steps, maps from "
                     f"{spec['first_map_seed']}; 95% CI over seeds):")
        for memory, v in measured_sizes:
            cov, contacts = v["coverage"], v["collisions_per_1000"]
            spread = f"± {cov['ci95']:.1%}" if v["runs"] > 1 else "(one seed)"
            lines.append(f"{memory:>6} {v['runs']:>4} {cov['mean']:>12.1%} {spread}   "
                         f"contacts/1000 {contacts['mean']:.2f}")
    return lines


def plot_figure6(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    steps = np.asarray(summary["steps"])
    measured_sizes = {m: d["validation"] for m, d in summary["memory"].items() if d.get("validation")}
    columns = 3 if measured_sizes else 2
    fig = Figure(figsize=(6 * columns, 4.5))
    panels = tuple(fig.add_subplot(1, columns, k + 1) for k in range(columns))
    for ax, wanted, title in ((panels[0], None, "short-term memory size"), (panels[1], ("0", "5"), "memory 0 vs 5")):
        for memory, data in summary["memory"].items():
            if wanted and memory not in wanted:
                continue
            mean, half = np.asarray(data["mean"]), np.asarray(data["ci95"])
            ax.plot(steps, mean, marker="o", markersize=3, label=f"memory {memory} ({seeds_text(data['runs'])})")
            ax.fill_between(steps, mean - half, mean + half, alpha=0.2)
        ax.set_xlabel("training steps")
        ax.set_ylabel("average reward per step of each episode")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if measured_sizes:
        _coverage_panel(panels[2], summary, measured_sizes)
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=110))


def _coverage_panel(ax, summary: dict, measured_sizes: dict) -> None:
    """Per memory size: coverage on validation maps (bars, 95% CI) and, on the right axis, the
    final average reward per step that Figure 6 plots (points, 95% CI)."""
    names = list(measured_sizes)
    x = np.arange(len(names))
    cov = [measured_sizes[m]["coverage"] for m in names]
    ax.bar(x, [100 * c["mean"] for c in cov], yerr=[100 * c["ci95"] for c in cov], capsize=4, alpha=0.6,
           color="tab:green", label="coverage (validation maps)")
    ax.set_xticks(x, [f"{m}\n({seeds_text(measured_sizes[m]['runs'])})" for m in names])
    ax.set_xlabel("short-term memory size")
    ax.set_ylabel("coverage at the episode's end (%)")
    spec = next(iter(measured_sizes.values()))["spec"]
    ax.set_title(f"validation coverage ({spec['episodes']} x {spec['steps']} steps) and final reward")
    reward = ax.twinx()
    reward.errorbar(x, [summary["memory"][m]["final_mean"] for m in names],
                    yerr=[summary["memory"][m]["final_ci95"] for m in names], fmt="o", color="tab:blue",
                    capsize=4, label="final average reward per step")
    reward.set_ylabel("final average reward per step")
    handles = ax.get_legend_handles_labels()
    more = reward.get_legend_handles_labels()
    ax.legend(handles[0] + more[0], handles[1] + more[1], fontsize=8, loc="lower right")
    ax.grid(alpha=0.3, axis="y")
