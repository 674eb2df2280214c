"""Env figures (docs/design.md §8): render, physics, full step, and a 2-process vector env."""

from __future__ import annotations

import time

import numpy as np

from bench.report import Result, result, timings
from hil_sim.world.env import EnvConfig, ExplorationEnv
from hil_sim.world.pybullet_import import pb
from hil_sim.world.sensors import camera_pose


def _bare_render(env: ExplorationEnv, width: int, height: int):
    """pybullet's own getCameraImage with no linearising, noise or copies: the floor."""
    cfg = env.config.world.camera
    pose = camera_pose(*env.world.pose(), cfg)
    client = env.world.client
    view = pb.computeViewMatrix(pose.position.tolist(), (pose.position + pose.axis).tolist(), pose.up.tolist(),
                                physicsClientId=client)
    proj = pb.computeProjectionMatrixFOV(cfg.vfov_deg, width / height, cfg.near_plane, cfg.far_plane,
                                         physicsClientId=client)
    return lambda: pb.getCameraImage(width, height, view, proj, renderer=pb.ER_TINY_RENDERER,
                                     flags=pb.ER_NO_SEGMENTATION_MASK, physicsClientId=client)


def _steps_per_second(env, steps: int, rng: np.random.Generator) -> float:
    actions = rng.integers(0, 3, size=steps)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def _vector_steps_per_second(steps: int, asynchronous: bool) -> float:
    """Two envs stepped together: in two worker processes, or one after the other here."""
    from hil_sim.world.vector import default_env, vector_env

    vec = vector_env([default_env, default_env], asynchronous=asynchronous)
    try:
        vec.reset(seed=1)
        rng = np.random.default_rng(1)
        for _ in range(20):
            vec.step(rng.integers(0, 3, size=2))
        t0 = time.perf_counter()
        for _ in range(steps):
            vec.step(rng.integers(0, 3, size=2))
        return 2 * steps / (time.perf_counter() - t0)
    finally:
        vec.close()


def _env_rates(config: EnvConfig, steps: int) -> tuple[float, float]:
    """(env steps/s, bare-render renders/s) over the same maps, episodes of 250 steps."""
    env = ExplorationEnv(config)
    try:
        rates, renders = [], []
        rng = np.random.default_rng(2)
        for episode in range(max(steps // 250, 1)):
            env.reset(seed=episode)
            rates.append(_steps_per_second(env, 250, rng))
            renders.append(1.0 / float(np.median(timings(_bare_render(env, 80, 60), 50))))
        return float(np.mean(rates)), float(np.mean(renders))
    finally:
        env.close()


def run(quick: bool = False) -> list[Result]:
    n = 200 if quick else 1000
    env = ExplorationEnv(EnvConfig(families=("rooms",), map_seeds=range(10_000, 10_001)))
    try:
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        ours80 = timings(lambda: env.world.depth(rng), n)
        bare80 = timings(_bare_render(env, 80, 60), n)
        ours640 = timings(lambda: env.world.depth(rng, 640, 480), max(n // 50, 5), warmup=1)
        bare640 = timings(_bare_render(env, 640, 480), max(n // 50, 5), warmup=1)
        period = timings(lambda: env.world.step(0.0, 0.0), n)
        substeps = env.config.world.physics_substeps
        bare_physics = timings(
            lambda: [pb.stepSimulation(physicsClientId=env.world.client) for _ in range(substeps)], n)
    finally:
        env.close()
    mix, mix_render = _env_rates(EnvConfig(), 2 * n)
    maze, maze_render = _env_rates(EnvConfig(families=("dead_ends",)), n)
    vector = _vector_steps_per_second(n // 2, asynchronous=True)
    serial = _vector_steps_per_second(n // 2, asynchronous=False)
    ms = 1e3
    return [
        result("env.step, training mix", mix, "steps/s", "bare 80x60 render alone, same maps", mix_render,
               ">= 400"),
        result("env.step, dead_ends (worst)", maze, "steps/s", "bare 80x60 render alone, same maps", maze_render),
        result("env.render_80x60 p50", np.median(ours80) * ms, "ms", "pybullet getCameraImage 80x60",
               np.median(bare80) * ms),
        result("env.render_80x60 p99", np.percentile(ours80, 99) * ms, "ms", "pybullet getCameraImage p99",
               np.percentile(bare80, 99) * ms),
        result("env.render_640x480 p50", np.median(ours640) * ms, "ms", "pybullet getCameraImage 640x480",
               np.median(bare640) * ms),
        result("world.control_period p50", np.median(period) * ms, "ms", f"bare stepSimulation x{substeps}",
               np.median(bare_physics) * ms),
        result("env.vector 2 procs (Async)", vector, "steps/s", "same 2 envs in 1 proc (Sync)", serial),
    ]
