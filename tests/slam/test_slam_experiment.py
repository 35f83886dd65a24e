"""The paper's experiment as defined in slam (slam/evaluation/experiment.py): the world, the
configuration and its checks, the seeding shared by every method, one task, the aggregation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from slam.errors import ModelError, SlamError
from slam.evaluation import run_method
from slam.evaluation.experiment import (
    BAILEY_WAYPOINTS,
    ExperimentConfig,
    ExperimentConfigError,
    Task,
    WorldConfig,
    aggregate,
    build_world,
    run_seed,
    run_task,
    simulate_task,
    split_method,
)

SHORT = WorldConfig(route_waypoints=2)


@pytest.fixture(scope="module")
def short_world():
    return build_world(SHORT)


def test_default_world_is_the_documented_one() -> None:
    """docs/slam.md: Bailey's 17 waypoints, 658 m, 8778 control steps, 1097 scans; the
    generated map has 408 landmarks and 8 to 17 of them visible per scan."""
    world = build_world()
    assert world.route.n_steps == 8778 and world.visibility.counts.size == 1097
    assert world.route.length_m() == pytest.approx(658, abs=1)
    assert world.landmarks.shape == (408, 2)
    assert (world.visibility.min, world.visibility.max) == (8, 17)
    assert world.visibility.mean == pytest.approx(12.7, abs=0.05)
    assert world.description.startswith("generated map: 408 landmarks stratified at 9000 per")


def test_short_and_given_worlds(short_world) -> None:
    assert short_world.route.n_steps == 1068 and short_world.visibility.counts.size == 133
    given = build_world(
        WorldConfig(landmarks=short_world.landmarks[:50], map_source="x_lm.csv",
                    waypoints=BAILEY_WAYPOINTS[:2])
    )
    assert given.description == "map x_lm.csv (50 landmarks)"
    np.testing.assert_array_equal(given.route.poses, short_world.route.poses)
    other_seed = build_world(replace(SHORT, map_seed=2))
    assert not np.array_equal(other_seed.landmarks, short_world.landmarks)


@pytest.mark.parametrize(
    "cfg,match",
    [
        (WorldConfig(landmarks=np.zeros((3, 3))), "landmarks must be"),
        (WorldConfig(waypoints=np.array([[0.0, np.nan]])), "waypoints must be finite"),
        (WorldConfig(density_per_km2=0.0), "density_per_km2 must be > 0"),
    ],
)
def test_world_config_is_checked(cfg: WorldConfig, match: str) -> None:
    with pytest.raises(ExperimentConfigError, match=match):
        build_world(cfg)


def test_experiment_config_checks_and_tasks() -> None:
    cfg = ExperimentConfig(runs=2, noises=("low", "high"), methods=("known", "nn+ideal"))
    cfg.check()
    # the ideal EKF has no Jacobian policy: it runs once, under standard
    assert cfg.cells() == [("standard", "known"), ("standard", "nn+ideal"), ("fej", "known")]
    tasks = cfg.tasks()
    assert len(tasks) == 12
    assert tasks[:4] == [
        Task("low", 0, "known", "standard"), Task("low", 0, "nn+ideal", "standard"),
        Task("low", 0, "known", "fej"), Task("low", 1, "known", "standard"),
    ]
    one = ExperimentConfig(runs=2, noises=("low", "high"), methods=("known", "nn+ideal"),
                           filters=("standard",))
    assert len(one.tasks()) == 8 and {t.filter for t in one.tasks()} == {"standard"}
    with pytest.raises(ExperimentConfigError, match="unknown filter 'ideal'"):
        ExperimentConfig(filters=("ideal",)).check()
    with pytest.raises(ExperimentConfigError, match="a filter is given twice"):
        ExperimentConfig(filters=("fej", "fej")).check()
    with pytest.raises(ExperimentConfigError, match="no cells"):
        ExperimentConfig(methods=("known+ideal",), filters=("fej",)).check()
    with pytest.raises(ExperimentConfigError, match="filter_noise_scale must be"):
        ExperimentConfig(filter_noise_scale=(1.0, 0.0)).check()
    assert split_method("nn+ideal") == ("nn", True) and split_method("jcbb") == ("jcbb", False)
    with pytest.raises(ExperimentConfigError, match="runs must be >= 1"):
        ExperimentConfig(runs=0).check()
    with pytest.raises(ExperimentConfigError, match="no methods"):
        ExperimentConfig(methods=()).check()
    with pytest.raises(ModelError, match="unknown noise level 'mid'"):
        ExperimentConfig(noises=("mid",)).check()
    with pytest.raises(SlamError, match="unknown association method 'foo'"):
        ExperimentConfig(methods=("known", "foo+ideal")).check()


def test_seeds_differ_per_noise_and_run_and_not_per_method(short_world) -> None:
    states = {
        tuple(run_seed(0, n, r).generate_state(4)) for n in ("low", "high") for r in range(3)
    }
    assert len(states) == 6
    a = run_task(short_world, "high", 1, "known", seed=3)
    b = run_task(short_world, "high", 1, "nn", seed=3)
    sim, assoc_seed = simulate_task(short_world, "high", 1, seed=3)
    np.testing.assert_array_equal(a.true_poses, b.true_poses)  # paired: the same truth
    assert a.outcomes.sum() == b.outcomes.sum() == sum(s.size for s in sim.scans)
    direct = run_method(sim, "nn", seed=assoc_seed, run_index=1)
    np.testing.assert_array_equal(direct.est_poses, b.est_poses)
    np.testing.assert_array_equal(direct.outcomes, b.outcomes)
    assert b.seed == assoc_seed and b.noise == "high" and b.run_index == 1
    ideal = run_task(short_world, "high", 1, "known+ideal", seed=3)
    assert ideal.method == "known+ideal"
    np.testing.assert_array_equal(ideal.true_poses, a.true_poses)


def test_aggregate_groups_by_filter_noise_and_method(short_world) -> None:
    cfg = ExperimentConfig(runs=2, noises=("low",), methods=("nn", "known"), seed=1,
                           filters=("standard", "fej"))
    results = [
        run_task(short_world, t.noise, t.run_index, t.method, cfg.seed, jacobians=t.filter)
        for t in cfg.tasks()
    ]
    agg = aggregate(cfg, short_world, list(reversed(results)))  # any order
    assert list(agg.summaries) == [
        ("standard", "low", "nn"), ("standard", "low", "known"),
        ("fej", "low", "nn"), ("fej", "low", "known"),
    ]
    assert agg.example_runs[("fej", "low", "known")].run_index == 0
    assert agg.example_runs[("fej", "low", "known")].jacobians == "fej"
    known = agg.summaries[("standard", "low", "known")]
    assert known.n_runs == 2 and agg.failures == [] and known.jacobians == "standard"
    assert known.outcomes["fp"] == 0
    # paired: the same truth and observations in both filters
    assert agg.summaries[("fej", "low", "known")].outcomes == known.outcomes
    failed = replace(results[1], failure="scan 3: CovarianceError: x")
    agg = aggregate(cfg, short_world, [results[0], failed, *results[2:]])
    assert agg.failures == ["standard/low/known/run 0: scan 3: CovarianceError: x"]
    with pytest.raises(ExperimentConfigError, match="standard/low/nn: 1 results for 2 runs"):
        aggregate(cfg, short_world, results[1:])


def test_the_example_in_docs_slam_md_runs() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "slam.md").read_text(encoding="utf-8")
    section = text[text.index("## The paper's experiment") :]
    start = section.index("```python\n") + len("```python\n")
    code = section[start : section.index("\n```", start)]
    scope: dict[str, object] = {}
    exec(compile(code, "docs/slam.md", "exec"), scope)  # noqa: S102 - the project's own doc
    summary = scope["summary"]
    assert summary.n_runs == 2 and summary.method == "nn"  # type: ignore[attr-defined]
    assert scope["world"].route.n_steps > 1068  # type: ignore[attr-defined]
