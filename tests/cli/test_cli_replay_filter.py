"""`hil replay --filter standard|fej`: the filter's Jacobian policy reaches the runner, is
recorded in the output's metadata and in results.json, and both keep the map of the synthetic
loop (tests/cli/test_cli_replay.py) inside its own covariance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hil.cli import main
from hil.commands.replay import replay
from logs import read_messages
from slam.policy import DEFAULT_JACOBIANS
from tests.cli.test_cli_replay import landmarks, write_log


@pytest.fixture(scope="module")
def loop(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay_filter") / "loop.mcap"
    write_log(path)
    return path


def test_both_policies_map_inside_their_covariance(loop: Path, tmp_path: Path) -> None:
    errors = {}
    for jac in ("standard", "fej"):
        res = replay(loop, tmp_path / f"{jac}.mcap", da="known", max_range_m=8.0, fov_deg=120.0,
                     jacobians=jac)
        log = res["_log"]
        assert res["filter"] == jac and res["_score"].association["fp"] == 0
        e = log.landmarks - landmarks()[log.landmark_owner]
        nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(log.landmark_covs), e)
        assert float(nees.max()) < 13.8155  # chi2(2, 0.999)
        errors[jac] = e
    # the policies are different filters: same association, different estimates
    assert not np.allclose(errors["standard"], errors["fej"])


def test_filter_option_in_metadata_and_results(loop: Path, tmp_path: Path) -> None:
    for jac in ("standard", "fej", None):
        out, rep = tmp_path / f"{jac}.mcap", tmp_path / f"rep_{jac}"
        argv = ["replay", str(loop), "--da", "known", "-o", str(out), "--report", str(rep)]
        assert main(argv + ([] if jac is None else ["--filter", jac])) == 0
        want = DEFAULT_JACOBIANS if jac is None else jac
        with out.open("rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        assert any(m.get("filter") == want for m in meta.values())
        nis = [r.decode() for r in read_messages([out], topics=["/slam/nis"])]
        assert len(nis) == 200  # one per decision (40 s at 5 Hz)
        assert all(m.jacobians == want and not m.gated for m in nis)  # known: not gated
        updated = [m for m in nis if m.nis is not None]
        assert updated and all(m.lower < m.dof < m.upper for m in updated)
        assert sum(len(m.pair_nis) for m in updated) == 297  # every true match of the log
        assert json.loads((rep / "results.json").read_text())["filter"] == want
        assert f"filter: `{want}`" in (rep / "report.md").read_text()
    with pytest.raises(SystemExit) as exc:  # argparse: usage error, exit 2
        main(["replay", str(loop), "-o", str(tmp_path / "x.mcap"), "--filter", "ideal"])
    assert exc.value.code == 2
