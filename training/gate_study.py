"""How well the swap's trial (controller/learning/trial.py) tells a worse model from an equal one.

`record`: reward streams of one model, the shipped one, frozen, with the online arm's ε = 0.1, on
the held-out maps of `mmqn adapt` (training/adaptation.py, its `frozen_eps` arm).
`replay`: trials replayed on them. Both "models" are the same stream, and the candidate's turns
are paid `loss` less per step: the issue's "a candidate worse by 0.05 per step". The old gate
(300 steps before and after a swap, rollback when the mean fell by more than 0.15) is replayed
on the same streams. Trials start every 500 steps along the streams laid end to end.
`carryover`: a real worse model. It is the shipped one with +BIAS on the forward action's output,
and it drives more into trouble. It drives alone, then in turns with the shipped model, and the
command prints what each one earned in its turns, against what they earn alone.

    python -m training.gate_study record runs/gate_streams.npz   # 10 runs of 8,000 steps: ~5 min
    python -m training.gate_study replay runs/gate_streams.npz [--block 10 --washout 0 --trial 3000]
    python -m training.gate_study carryover [--bias 1.0 --block 10 --seeds 0 1 2 3 4 5]   # ~10 min
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from controller.actions import LEFT
from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.learning.model_swap import SwapConfig, build_candidate
from controller.learning.reward import trained_reward
from controller.learning.trial import replay_stream
from controller.policy.contract import check_model_file
from controller.policy.model_file import read_weights
from controller.policy.onnx_policy import PolicyConfig, QPolicy
from training.adaptation import AdaptConfig, env_for, readings_of, run_arm

SCALE = 10   # rewards are stored as int8 tenths: the reward's values (-2, -1, -0.1, 0.2) are all tenths


def record(path: Path, seeds: tuple[int, ...] = tuple(range(10)), steps: int = 8000) -> np.ndarray:
    cfg = AdaptConfig(steps=steps, seeds=seeds)
    streams = np.stack([run_arm("frozen_eps", seed, cfg)["rows"][:, 0] for seed in seeds])
    codes = np.round(streams * SCALE).astype(np.int8)
    assert np.allclose(codes / SCALE, streams), "a reward that is not a whole number of tenths"
    np.savez_compressed(path, rewards=codes, seeds=np.array(seeds))
    return streams


def load(path: Path) -> np.ndarray:
    with np.load(path) as data:
        return data["rewards"].astype(np.float64) / SCALE


def replay(streams: np.ndarray, cfg: SwapConfig, losses: tuple[float, ...] = (0.0, 0.03, 0.05, 0.1, 0.2),
           stride: int = 500) -> list[dict[str, float]]:
    """Per loss: the share of trials rolled back (new gate and old) and the transitions to a rollback."""
    line = streams.reshape(-1)
    starts = range(300, len(line) - max(cfg.trial, 300) + 1, stride)
    rows = []
    for loss in losses:
        verdicts = [replay_stream(line[t:], loss, cfg) for t in starts]
        steps = [k for outcome, k, _ in verdicts if outcome == "rollback"]
        old = [line[t - 300:t].mean() - (line[t:t + 300].mean() - loss) > 0.15 for t in starts]
        rows.append({"loss": loss, "trials": len(verdicts), "rolled_back": len(steps) / len(verdicts),
                     "median_steps": float(np.median(steps)) if steps else float("nan"),
                     "old_gate_rolled_back": float(np.mean(old))})
    return rows


def noise(streams: np.ndarray, cfg: SwapConfig, stride: int = 50) -> dict[str, float]:
    """For one model: the spread of a 300-step before/after difference and of a trial's paired one."""
    before_after = [stream[t:t + 300].mean() - stream[t - 300:t].mean()
                    for stream in streams for t in range(300, len(stream) - 300 + 1, stride)]
    paired = []
    for stream in streams:
        for t in range(0, len(stream) - cfg.trial + 1, stride):
            turns = stream[t:t + cfg.trial].reshape(2 * cfg.pairs, cfg.block)[:, cfg.washout:].mean(axis=1)
            paired.append(turns[1::2].mean() - turns[0::2].mean())
    return {"per_step_std": float(streams.std()), "before_after_300_std": float(np.std(before_after)),
            "paired_trial_std": float(np.std(paired))}


def carryover(bias: float, block: int, seeds: tuple[int, ...], steps: int = 8000) -> dict[str, float]:
    """Mean reward per step of the forward-biased model and the shipped one, alone and in turns."""
    cfg = AdaptConfig(steps=steps)
    config = ControllerConfig(learning=False, epsilon=cfg.explore_epsilon)   # the frozen_eps arm's
    contract = config.expected_contract()
    base = QPolicy.load(cfg.model, contract)
    weights = [(w.copy(), b.copy()) for w, b in read_weights(check_model_file(cfg.model, contract)[0])]
    weights[-1][1][2] += bias                       # output 2 is FORWARD
    worse = build_candidate(weights, base.metadata, contract, 1, PolicyConfig(), logging.getLogger("mmqn.gate"))
    out: dict[str, list[float]] = {k: [] for k in ("base_alone", "worse_alone", "base_turns", "worse_turns")}
    for seed in seeds:
        for mode in ("base", "worse", "turns"):
            env, _ = env_for(seed, cfg, trained_reward(base.metadata.training_config))
            obs, _ = env.reset(seed=seed)
            controller = Controller(config, worse if mode == "worse" else base, np.random.default_rng(1000 + seed),
                                    0.0)
            rows = np.zeros((steps, 2))
            for k in range(steps):
                arm = {"base": 0, "worse": 1}.get(mode, (k // block) % 2)    # turns: the shipped one first
                controller.policy = worse if arm else base
                t = k * config.control_period_s
                command = controller.step(readings_of(obs, t, env.config.world.ir.max_range), t)
                obs, r, _, _, _ = env.step(command.action if command.action is not None else LEFT)
                rows[k] = (r, arm)
            env.close()
            if mode == "turns":
                out["base_turns"].append(float(rows[rows[:, 1] == 0, 0].mean()))
                out["worse_turns"].append(float(rows[rows[:, 1] == 1, 0].mean()))
            else:
                out[f"{mode}_alone"].append(float(rows[:, 0].mean()))
        print(f"seed {seed}: " + "  ".join(f"{k} {v[-1]:+.4f}" for k, v in out.items()), flush=True)
    means = {k: float(np.mean(v)) for k, v in out.items()}
    means["loss_alone"] = means["base_alone"] - means["worse_alone"]
    means["loss_in_turns"] = means["base_turns"] - means["worse_turns"]
    return means


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.gate_study", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    for name in ("record", "replay"):
        p = sub.add_parser(name)
        p.add_argument("file", type=Path)
        p.add_argument("--block", type=int, default=SwapConfig.block)
        p.add_argument("--washout", type=int, default=SwapConfig.washout)
        p.add_argument("--trial", type=int, default=SwapConfig.trial)
    p = sub.add_parser("carryover")
    p.add_argument("--bias", type=float, default=1.0)
    p.add_argument("--block", type=int, default=SwapConfig.block)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    args = parser.parse_args(argv)
    if args.what == "carryover":
        means = carryover(args.bias, args.block, tuple(args.seeds))
        print("mean: " + "  ".join(f"{k} {v:+.4f}" for k, v in means.items()))
        return 0
    streams = record(args.file) if args.what == "record" else load(args.file)
    cfg = replace(SwapConfig(), block=args.block, washout=args.washout, trial=args.trial)
    print(f"{len(streams)} streams of {streams.shape[1]} steps; trial {cfg.trial} in turns of {cfg.block} "
          f"(washout {cfg.washout}), margin {cfg.margin}, keep_z {cfg.keep_z}, early_z {cfg.early_z} from "
          f"{cfg.early_after}")
    print("  ".join(f"{k} {v:.4f}" for k, v in noise(streams, cfg).items()))
    print("loss  trials  rolled back  median steps to rollback  old gate rolled back")
    for row in replay(streams, cfg):
        print(f"{row['loss']:4.2f}  {row['trials']:6d}  {row['rolled_back']:11.3f}  {row['median_steps']:24.0f}  "
              f"{row['old_gate_rolled_back']:20.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
