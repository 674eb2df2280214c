"""`mmqn eval`'s baselines: the hand rules on synthetic ranges, the frontier ceiling on a small
map, the episode's room and timed-coverage figures, the table's ratio columns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.actions import FORWARD, LEFT, RIGHT
from controller.policy.hand_rules import CoverageArbiter, CoverageArbiterConfig, Mode, WallFollowConfig, WallFollower
from controller.policy.reactive import ReactiveConfig, ReactivePolicy

CLEAR_IR = np.array([math.inf, math.inf, math.inf])


def ranges(left: float = 5.0, centre: float = 5.0, right: float = 5.0) -> np.ndarray:
    r = np.full(80, 5.0, dtype=np.float32)
    r[:20], r[20:60], r[60:] = left, centre, right
    return r


def test_the_latched_rule_keeps_its_turn_and_the_plain_one_re_decides():
    latched, plain = ReactivePolicy(), ReactivePolicy(ReactiveConfig(latch=False))
    first = ranges(left=0.9, centre=0.5, right=1.2)      # nearer on the left: turn right
    then = ranges(left=1.2, centre=0.5, right=0.9)       # now nearer on the right, still blocked
    assert latched.act(first) == plain.act(first) == RIGHT
    assert latched.act(then) == RIGHT and plain.act(then) == LEFT
    assert latched.act(ranges()) == FORWARD and latched.act(then) == LEFT   # clear ahead: the latch is let go


def test_the_wall_follower_keeps_the_wall_on_its_right():
    wf = WallFollower(WallFollowConfig(lost_steps=6))
    assert wf.act(ranges(), CLEAR_IR) == FORWARD and not wf.following          # no wall yet: seek
    assert wf.act(ranges(centre=0.6), CLEAR_IR) == LEFT                        # a wall ahead: turn it to the right
    assert wf.act(ranges(right=0.8), np.array([math.inf, math.inf, 0.8])) == FORWARD   # in the band
    assert wf.act(ranges(right=0.4), CLEAR_IR) == LEFT                         # too near: away
    assert wf.act(ranges(right=5.0), np.array([math.inf, math.inf, -math.inf])) == LEFT   # IR: closer than its min
    arc = [wf.act(ranges(), CLEAR_IR) for _ in range(6)]                       # the wall ends: round the corner
    assert arc == [FORWARD, FORWARD, RIGHT] * 2
    assert wf.act(ranges(), CLEAR_IR) == FORWARD and not wf.following          # lost: straight on
    assert [wf.act(ranges(), CLEAR_IR) for _ in range(3)] == [FORWARD] * 3
    left = WallFollower(WallFollowConfig(side=LEFT))
    assert left.act(ranges(left=0.4), CLEAR_IR) == RIGHT


def test_the_wall_follower_moves_past_an_edge_that_flips_with_one_turn():
    # Seen on training map 9970: a wall edge at the right section's border reads 0.38 m at one
    # heading and 2.7 m one turn step (0.16 rad) to the left. Turning back towards the wall straight
    # after turning away had the robot turn left, right, left... for hundreds of steps, never moving.
    wf = WallFollower()
    wf.act(ranges(right=0.8), CLEAR_IR)                  # following
    heading, actions = 0, []
    for _ in range(30):
        a = wf.act(ranges(right=0.38 if heading == 0 else 2.7), CLEAR_IR)
        heading += {LEFT: 1, RIGHT: -1, FORWARD: 0}[a]
        heading = max(heading, 0)
        actions.append(a)
    assert actions.count(FORWARD) >= 10


@pytest.mark.parametrize("make", [WallFollower, CoverageArbiter])
def test_a_rule_turns_the_shields_way_after_its_forward_was_turned(make):
    # Seen on training maps: the shield turned the forward right (a kept bumper contact ahead), the
    # wall follower turned left (its wall too near), the contact came back ahead... for 30 s.
    rule = make()
    if isinstance(rule, CoverageArbiter):
        rule.mode = Mode.WALL
        rule._wall_for = 10_000
    rule.act(ranges(right=0.8), CLEAR_IR)
    assert rule.act(ranges(right=0.8), CLEAR_IR) == FORWARD
    rule.driven(RIGHT)                                            # the shield turned it
    assert [rule.act(ranges(right=0.4), CLEAR_IR) for _ in range(3)] == [RIGHT] * 3   # not back LEFT
    rule.driven(RIGHT)
    assert rule.act(ranges(right=0.8), CLEAR_IR) == FORWARD
    rule.driven(FORWARD)                                          # a forward driven: its own turns again
    assert rule.act(ranges(right=0.4), CLEAR_IR) == LEFT


def test_the_arbiter_switches_modes_as_its_config_says():
    cfg = CoverageArbiterConfig(spiral_steps=20, spiral_growth=0.5, wall_steps=(5, 5), bounces=2,
                                bounce_turn=(3, 3), spot_after=8)
    arb = CoverageArbiter(cfg)
    spiral = [arb.act(ranges(), CLEAR_IR) for _ in range(20)]
    assert arb.mode is Mode.SPIRAL and set(spiral) == {FORWARD, LEFT}
    turns = [k for k, a in enumerate(spiral) if a == LEFT]
    assert np.all(np.diff(turns) >= 2) and turns[-1] - turns[-2] > turns[1] - turns[0]   # it widens
    arb.act(ranges(), CLEAR_IR)
    assert arb.mode is Mode.WALL                                   # the spiral's time is up
    for _ in range(4):
        arb.act(ranges(), CLEAR_IR)
    arb.act(ranges(), CLEAR_IR)
    assert arb.mode is Mode.BOUNCE                                 # after wall_steps
    blocked = ranges(left=1.0, centre=0.5, right=2.0)
    assert [arb.act(blocked, CLEAR_IR) for _ in range(3)] == [RIGHT] * 3   # a bounce: 3 steps away from the left
    assert arb.act(ranges(), CLEAR_IR) == FORWARD
    arb.act(blocked, CLEAR_IR)
    arb.act(ranges(), CLEAR_IR)
    arb.act(ranges(), CLEAR_IR)
    arb.act(ranges(), CLEAR_IR)
    assert arb.mode is Mode.WALL                                   # two bounces: follow a wall again
    assert [m for _, m in arb.switches] == [Mode.SPIRAL, Mode.WALL, Mode.BOUNCE, Mode.WALL]
    arb = CoverageArbiter(cfg)
    arb.act(blocked, CLEAR_IR)
    assert arb.mode is Mode.WALL                                   # a spiral ends at an obstacle
    with pytest.raises(ValueError, match="wall_steps"):
        CoverageArbiterConfig(wall_steps=(5, 2))


def _small_env(steps: int):
    from hil_sim.world.config import WorldConfig
    from hil_sim.world.env import EnvConfig, ExplorationEnv
    from hil_sim.world.grid import MapConfig

    world = WorldConfig(map=MapConfig(width_m=6.0, height_m=6.0))
    return ExplorationEnv(EnvConfig(world=world, families=("rooms",), map_seeds=range(9970, 9980),
                                    max_episode_steps=steps))


def test_the_frontier_ceiling_covers_more_than_random_on_a_small_map():
    from controller.core.config import ControllerConfig
    from training.eval_policies import random_candidate
    from training.evaluate import run_episode
    from training.frontier import FrontierExplorer
    from training.pipeline import ObservationPipeline

    env = _small_env(300)
    try:
        pipeline = ObservationPipeline(0, ControllerConfig(memory_frames=0), env.config.world.ir.max_range)
        results = {}
        for name, make in (("random", random_candidate(0).make), ("frontier", FrontierExplorer)):
            policy = make()
            results[name] = run_episode(env, pipeline, policy, seed=1, map_seed=9971, family="rooms", steps=300,
                                        use_shield=True)
        assert policy.goals >= 2 and policy.free.sum() > 100     # it mapped and chose goals on its map
        assert results["frontier"].coverage > 1.3 * results["random"].coverage, results
        assert results["frontier"].seen > results["random"].seen
    finally:
        env.close()


def test_an_episode_reports_coverage_at_times_rooms_and_leaving_the_start_room(monkeypatch):
    import training.evaluate as evaluate
    from controller.core.config import ControllerConfig
    from training.pipeline import ObservationPipeline

    monkeypatch.setattr(evaluate, "COVERAGE_AT_S", (2, 100))     # at steps 10 and 500: a 20-step episode
    env = _small_env(20)
    try:
        pipeline = ObservationPipeline(0, ControllerConfig(memory_frames=0), env.config.world.ir.max_range)
        result = evaluate.run_episode(env, pipeline, lambda p: FORWARD, seed=0, map_seed=9971, family="rooms",
                                      steps=20, use_shield=True)
        m = result.metrics()
        assert m["coverage_2s"] is not None and 0 < m["coverage_2s"] <= m["coverage"]
        assert m["coverage_100s"] is None                          # the run was not that long
        assert set(result.row()) == {"coverage", "seen", "collisions_per_1000", "stuck_fraction", "reward",
                                     "vetoes"}                     # training's eval.csv columns stay as they were
        # a scripted walk from one room's core into another's
        log = evaluate.RoomLog(env, env.trajectory[0])
        cores = log.rooms.labels
        other = next(label for label in range(1, log.rooms.count + 1) if label != log.start)
        xy = log.rooms.points.xy(np.flatnonzero(cores.ravel() == other)[:1])[0]
        log.observe(env.trajectory[0], 0.2)
        assert log.left_s is None
        log.observe(np.array([xy[0], xy[1], 0.0]), 7.4)
        log.observe(env.trajectory[0], 7.6)
        assert log.left_s == 7.4 and len(log.visited) == 2 and log.on_map >= 2
    finally:
        env.close()


@pytest.mark.parametrize("map_start", [True, False])
def test_eval_starts_at_each_maps_own_start_or_at_random(monkeypatch, map_start):
    """`mmqn eval --map-start` (the HIL case): every episode starts at its map's own start pose;
    without it, at a random free pose."""
    import training.eval_policies as ep

    starts = []

    def spy(env, *args, **kwargs):
        result = real(env, *args, **kwargs)
        starts.append((np.asarray(env.trajectory[0][:2]), np.asarray(env.grid.start[:2])))
        return result

    real = ep.run_episode
    monkeypatch.setattr(ep, "run_episode", spy)
    ep.evaluate([ep.random_candidate(0)], 2, 3, ("rooms", "paper"), map_seeds=range(10040, 10042),
                map_start=map_start)
    assert len(starts) == 4     # two episodes, shield on and off
    at_start = [bool(np.allclose(pose, start, atol=0.02)) for pose, start in starts]
    assert all(at_start) if map_start else not any(at_start), starts


def test_the_table_gains_ratio_columns_to_the_best_hand_rule_and_the_ceiling(capsys):
    from mmqn_cli.eval import print_table
    from training.eval_policies import summarise, with_ratios

    def row(policy, kind, shield, coverage):
        episode = {"coverage": coverage, "seen": 0.5, "collisions_per_1000": 0.0, "stuck_fraction": 0.0,
                   "reward": 0.0, "vetoes": 0, "coverage_300s": coverage, "coverage_900s": None,
                   "left_start_room": False, "left_start_room_s": None, "rooms_visited": 1, "rooms_on_map": 1}
        return {"policy": policy, "shield": shield, "episodes": 1, "kind": kind, **summarise([episode])}

    rows = with_ratios([row("random", "random", True, 0.1), row("a", "hand rule", True, 0.2),
                        row("b", "hand rule", False, 0.5), row("c", "hand rule", True, 0.25),
                        row("frontier", "ceiling", True, 0.4), row("model", "learned", True, 0.3)])
    by = {(r["policy"], r["shield"]): r for r in rows}
    assert by[("model", True)]["coverage_vs_best_hand_rule"] == pytest.approx(0.3 / 0.25)   # the shielded best
    assert by[("model", True)]["coverage_vs_ceiling"] == pytest.approx(0.75)
    assert by[("frontier", True)]["coverage_vs_ceiling"] == pytest.approx(1.0)
    assert by[("random", True)]["coverage_900s"] is None and by[("random", True)]["left_start_room"] is None
    print_table(rows)
    out = capsys.readouterr().out
    assert "/hand" in out and "/ceil" in out and " 1.20 " in out and "sim-only" in out
    assert with_ratios([row("x", "learned", True, 0.3)])[0]["coverage_vs_ceiling"] is None


def test_the_ceiling_picks_an_uncovered_goal_ahead_rather_than_one_as_near_behind():
    # On the training maps the nearest-first cover goals, 0.4 m off in any direction, cost more
    # turning in place than driving: 29% coverage against 47% with a radian counted as 0.6 m.
    pytest.importorskip("scipy")
    from training.frontier import FrontierConfig, FrontierExplorer

    def goal_bearing(turn_cost: float) -> float:
        fe = FrontierExplorer(FrontierConfig(cover=True, turn_cost=turn_cost))
        fe.hits = np.zeros((40, 40), dtype=np.int32)
        fe.passes = np.ones_like(fe.hits)
        fe.hits[[0, -1], :] = fe.hits[:, [0, -1]] = 5                # a wall round a 4 m room
        fe.covered = np.zeros(fe.hits.shape, dtype=bool)
        fe.set_aside = np.zeros(fe.hits.shape, dtype=bool)
        fe._pose = (2.0, 2.0, 0.0)                                    # facing +x
        fe._disc(fe.covered, (2.0, 2.0), 0.2)
        fe._plan()
        assert fe.goal is not None
        gx, gy = fe.centre(fe.goal)
        return abs(math.atan2(gy - 2.0, gx - 2.0))

    assert goal_bearing(0.6) < 0.3
    assert goal_bearing(0.0) > 1.0            # the raster's first of the nearest: not ahead
