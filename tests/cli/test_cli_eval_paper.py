"""``hil eval paper`` on a tiny configuration: every file, sane numbers, clear errors."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from hil.cli import main

TINY = ["eval", "paper", "--runs", "2", "--route-waypoints", "2", "--methods", "known,nn"]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def dask_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval_dask")
    assert main([*TINY, "--workers", "1", "-o", str(out)]) == 0
    return out


def test_eval_paper_writes_everything(dask_out: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hil.commands.eval import paper_output_names

    assert sorted(p.name for p in dask_out.iterdir()) == sorted(
        paper_output_names(("low", "high"), ("standard", "fej")))
    for f in ("standard", "fej"):
        for name in (f"nees_{f}_low.png", f"nees_{f}_high.png", f"nis_{f}_low.png",
                     f"map_{f}.png"):
            data = (dask_out / name).read_bytes()
            assert data[:8] == PNG and len(data) > 10_000
    assert (dask_out / "nees_filters.png").read_bytes()[:8] == PNG
    lm = (dask_out / "map_lm.csv").read_text().splitlines()
    assert lm[0] == "x,y"
    res = json.loads((dask_out / "results.json").read_text())
    world = res["world"]
    assert world["landmarks"] == len(lm) - 1
    assert world["control_steps"] == 1068 and world["scans"] == 133
    assert 8 <= world["visible_per_scan"]["min"] <= world["visible_per_scan"]["max"] <= 20
    assert res["nees_bounds"]["lower"] == pytest.approx(0.6187, abs=1e-4)
    assert res["nees_bounds"]["upper"] == pytest.approx(7.2247, abs=1e-4)
    assert set(res["results"]) == {
        f"{f}/{n}/{m}" for f in ("standard", "fej") for n in ("low", "high")
        for m in ("known", "nn")
    }
    assert res["config"]["filters"] == ["standard", "fej"]
    assert res["config"]["scenario"] == "paper" and res["world"]["blind"] is None
    for key, r in res["results"].items():
        f = r["fractions"]
        assert f["inside"] + f["above"] + f["below"] == pytest.approx(1.0)
        assert len(r["mean_nees"]) == 133
        assert all(v is None or v > 0 for v in r["mean_nees"])
        assert sum(r["outcomes"].values()) == r["observations"]
        assert r["n_runs"] == 2 and r["n_failed"] == 0
        assert 0.0 < r["position_rmse_m"] < 5.0
        assert r["time_per_scan_ms_mean"] > 0.0
        assert r["jacobians"] == key.split("/")[0]
        assert len(r["mc_nis"]) == 133 and r["nis_verdict"]["dof"] > 0
        assert [w["label"] for w in r["time_windows"]] == ["0-27 s"]
        if key.endswith("known"):
            assert r["outcomes"]["fp"] == 0 and r["right_scan_fraction"] == 1.0
            assert r["nis_verdict"]["expected"] == 1.0
        else:
            assert r["nis_verdict"]["expected"] == pytest.approx(0.953483, abs=1e-6)
    # paired: every method and filter saw the same observations in the same runs
    obs = {r["observations"] for r in res["results"].values()}
    assert len(obs) == 1
    assert set(res["cpu_time_s_per_filter"]) == {"standard", "fej"}
    # what the tasks ran on is measured, not assumed: one local worker with one thread here
    cores = len(os.sched_getaffinity(0))
    assert res["parallelism"] == {
        "task_threads": 1, "cores_available": cores, "where": "on 1 local Dask worker process(es)"
    }
    report = (dask_out / "report.md").read_text()
    assert f"this process may use {cores} core(s) (os.sched_getaffinity)" in report
    assert "the tasks ran on 1 thread(s) on 1 local Dask worker process(es)" in report
    assert "| standard | low | known |" in report and "| fej | high | nn |" in report
    assert "## NIS: consistency without the truth" in report
    assert "## Warnings from the NIS (no truth used)" in report
    assert "[0.6187, 7.2247]" in report
    assert "the other way round" in report


def test_in_process_matches_dask(dask_out: Path, tmp_path: Path) -> None:
    assert main([*TINY, "--workers", "0", "-o", str(tmp_path)]) == 0
    a = json.loads((dask_out / "results.json").read_text())["results"]
    in_process = json.loads((tmp_path / "results.json").read_text())
    assert in_process["parallelism"]["where"] == "in this process"
    b = in_process["results"]
    for key in a:
        assert a[key]["outcomes"] == b[key]["outcomes"]
        assert a[key]["mean_nees"] == b[key]["mean_nees"]  # bit for bit


def test_missing_method_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import slam.association as assoc

    monkeypatch.setitem(assoc.ASSOCIATORS, "lsda", ("slam.association.not_there", "X"))
    code = main([*TINY[:-1], "known,lsda", "--workers", "0", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert err == (
        "hil: error: association method 'lsda' is not available: module "
        "slam.association.not_there does not exist\n"
    )
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "args,message",
    [
        (["--noise", "low,mid"], "unknown noise level 'mid' (known: low, high)"),
        (["--methods", "known,foo"], "unknown association method 'foo'"),
        (["--runs", "0"], "--runs must be >= 1"),
        (["--filter", "standard,ideal"], "unknown filter 'ideal' (known: standard, fej)"),
        (["--map", "/nonexistent/x_lm.csv"], "/nonexistent/x_lm.csv: cannot read"),
    ],
)
def test_bad_arguments(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*TINY, "--workers", "0", *args, "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"hil: error: {message}") and err.count("\n") == 1


def test_bad_map_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad_lm.csv"
    bad.write_text("x,y\n1.0,2.0\n3.0\n")
    assert main([*TINY, "--workers", "0", "--map", str(bad), "-o", str(tmp_path / "o")]) == 2
    assert "bad_lm.csv: line 3: expected 2 columns, got 1" in capsys.readouterr().err


def test_existing_scheduler(dask_out: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0"
    ) as cluster:
        code = main([*TINY, "--scheduler", cluster.scheduler_address, "-o", str(tmp_path)])
    assert code == 0
    a = json.loads((dask_out / "results.json").read_text())
    b = json.loads((tmp_path / "results.json").read_text())
    assert b["config"]["scheduler"] == cluster.scheduler_address
    assert b["parallelism"]["task_threads"] == 1
    assert b["parallelism"]["where"] == f"on 1 Dask worker(s) of {cluster.scheduler_address}"
    assert a["results"]["fej/high/nn"]["mean_nees"] == b["results"]["fej/high/nn"]["mean_nees"]


def test_one_filter_and_the_blind_loop(tmp_path: Path) -> None:
    """--filter standard runs only that filter; --scenario blind-loop continues the route and
    blanks the blind stretch, and the report has the re-entry table."""
    args = ["eval", "paper", "--runs", "1", "--noise", "low", "--methods", "known",
            "--filter", "standard", "--scenario", "blind-loop", "--blind-s", "20",
            "--workers", "0", "-o", str(tmp_path)]
    assert main(args) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["map_lm.csv", "map_standard.png", "nees_standard_low.png",
                     "nis_standard_low.png", "report.md", "results.json"]
    res = json.loads((tmp_path / "results.json").read_text())
    blind = res["world"]["blind"]
    assert blind["reentry_s"] == pytest.approx(216.4) and blind["start_s"] == pytest.approx(196.4)
    assert res["world"]["scans"] == 1328
    r = res["results"]["standard/low/known"]
    assert r["reentry"]["blind_s"] == pytest.approx(20.0)
    assert r["outcomes"]["fp"] == 0 and r["reentry"]["fp_per_run"] == 0.0
    # no observation in the blind stretch: no update, no NIS
    k0, k1 = blind["start_scan"], blind["reentry_scan"]
    assert all(v is None for v in r["mc_nis"][k0:k1])
    report = (tmp_path / "report.md").read_text()
    assert "## Re-entry after the blind stretch (196.4-216.4 s)" in report
    assert "196-216 s (blind)" in report


def test_noise_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "noise.toml"
    cfg.write_text("[filter_noise]\ncontrol_cov_scale = 4.0\n")
    base = ["eval", "paper", "--runs", "1", "--route-waypoints", "2", "--noise", "low",
            "--methods", "known", "--filter", "fej", "--workers", "0"]
    assert main([*base, "--noise-config", str(cfg), "-o", str(tmp_path / "a")]) == 0
    res = json.loads((tmp_path / "a" / "results.json").read_text())
    assert res["config"]["filter_noise_scale"] == [4.0, 1.0]
    assert "The filters assume 4 Q and 1 R" in (tmp_path / "a" / "report.md").read_text()
    cfg.write_text("[filter_noise]\ncontrol_cov_scale = -1\n")
    capsys.readouterr()
    assert main([*base, "--noise-config", str(cfg), "-o", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "filter_noise.control_cov_scale must be a number > 0, got -1" in err
    cfg.write_text("[filter_noise]\nq = 2\n")
    assert main([*base, "--noise-config", str(cfg), "-o", str(tmp_path / "b")]) == 2
    assert "unknown key 'q' in [filter_noise]" in capsys.readouterr().err


def test_calibrate_suggests_and_writes_a_config(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    start = tmp_path / "start.toml"
    start.write_text("[filter_noise]\ncontrol_cov_scale = 4.0\nsensor_cov_scale = 1.0\n")
    out = tmp_path / "suggested.toml"
    assert main(["eval", "calibrate", "--route-waypoints", "3", "--noise-config", str(start),
                 "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "suggested: control_cov_scale = " in text and f"wrote {out}" in text
    from hil.commands.eval import read_noise_config

    q, r = read_noise_config(out)
    # the filter had 4 Q; the truth is Q: the suggestion (absolute, as a config) is about 1
    assert 0.7 < q < 1.5 and 0.9 < r < 1.1
    assert main(["eval", "calibrate", "--route-waypoints", "3", "-o", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
