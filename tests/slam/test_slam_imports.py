"""What ``hil replay``'s SLAM stage imports: slam.evaluation's names load from their modules
when first read, and the replay's modules do not load the evaluation runner, the simulator or
the consistency tools (tests in a fresh interpreter: this one has imported everything)."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import slam.evaluation


def _loaded_after(imports: str) -> set[str]:
    code = f"import sys; {imports}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return set(out.stdout.split())


def test_the_replay_modules_load_no_evaluation_runner_or_simulator() -> None:
    loaded = _loaded_after("import hil.pipeline.slam_stage, slam.evaluation.scoring, "
                           "slam.association.lsda")
    assert "slam.evaluation.scoring" in loaded and "slam.evaluation.nis" in loaded
    for name in ("slam.evaluation.runner", "slam.evaluation.consistency",
                 "slam.evaluation.summary", "slam.evaluation.experiment", "slam.sim.simulate"):
        assert name not in loaded, name


@pytest.mark.parametrize("name", slam.evaluation.__all__)
def test_every_public_name_is_its_modules(name: str) -> None:
    home = importlib.import_module(f"slam.evaluation.{slam.evaluation._HOMES[name]}")
    assert getattr(slam.evaluation, name) is getattr(home, name)
    assert name in dir(slam.evaluation)


def test_an_unknown_name_is_an_attribute_error_and_submodules_still_import() -> None:
    with pytest.raises(AttributeError, match="no_such_name"):
        slam.evaluation.no_such_name  # noqa: B018
    from slam.evaluation import experiment

    assert experiment.__name__ == "slam.evaluation.experiment"
    assert set(slam.evaluation._HOMES) == set(slam.evaluation.__all__)


def test_the_nis_names_are_still_in_consistency() -> None:
    from slam.evaluation import consistency, nis

    for name in ("CONFIDENCE", "DEFAULT_WINDOW_S", "PAIR_NIS_HIGH", "PAIR_NIS_LOW",
                 "WARN_FRACTION", "nis_bounds", "truncated_pair_moments",
                 "expected_nis_per_dof"):
        assert getattr(consistency, name) is getattr(nis, name)
