"""hil import mrclam: the importer on a synthetic MRCLAM dataset (always) and on Dataset6
(``realdata``): topics, the moving-object flag, the noise model, every malformed-line case,
byte-reproducibility."""

from __future__ import annotations

import math
import re
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.cli import main
from hil_mocks.datasets import DatasetFileError, DatasetLineError, NoiseEstimateError
from hil_mocks.datasets import mrclam as m
from hil_mocks.datasets import synthetic as sy
from hil_mocks.datasets.robust import robust_stats
from logs import read_messages

ROBOT_BARCODES = {5, 14, 41, 32, 23}
HEADER_LINES = 3  # the synthetic files' header: data starts on line 4


@pytest.fixture(scope="module")
def syn() -> sy.Synthetic:
    return sy.synthesize(sy.SyntheticConfig(duration_s=60.0, seed=3))


@pytest.fixture
def syn_dir(tmp_path: Path, syn: sy.Synthetic) -> Path:
    return sy.write_mrclam(tmp_path / "SynData", syn)


@pytest.fixture(scope="module")
def syn_log(tmp_path_factory: pytest.TempPathFactory, syn: sy.Synthetic
            ) -> tuple[Path, m.ImportReport]:
    d = sy.write_mrclam(tmp_path_factory.mktemp("syn") / "SynData", syn)
    out = d.parent / "syn.mcap"
    return out, m.import_mrclam(d, 1, out)


def _replace_line(path: Path, line: int, text: str) -> None:
    lines = path.read_text().split("\n")
    lines[line - 1] = text
    path.write_text("\n".join(lines))


def _line(path: Path, line: int) -> str:
    return path.read_text().split("\n")[line - 1]


# ---- times and geometry --------------------------------------------------------------------
def test_time_is_parsed_exactly() -> None:
    assert m.time_ns("1248444187.156") == 1_248_444_187_156_000_000
    assert m.time_ns("1248444187") == 1_248_444_187_000_000_000
    assert m.time_ns("0.000000001") == 1
    # float multiplication is 128 ns off here (46458 of robot 1's 61785 odometry times are off)
    assert m.time_ns("1248444187.186") == 1_248_444_187_186_000_000
    assert int(float("1248444187.186") * 1e9) - 1_248_444_187_186_000_000 == 128


@given(st.integers(0, 4_000_000_000), st.integers(0, 999_999_999))
def test_time_round_trips_through_its_text(seconds: int, nanos: int) -> None:
    t = seconds * 1_000_000_000 + nanos
    assert m.time_ns(m.format_s(t)) == t


@pytest.mark.parametrize("v, w", [(0.1, 0.4), (0.086, -0.398), (0.2, 1e-9), (0.0, 0.3),
                                  (0.1, 0.0)])
def test_arc_increment_matches_fine_euler_integration(v: float, w: float) -> None:
    dt = 0.7
    n = 200_000
    h = dt / n
    th = np.arange(n) * w * h
    x, y = float(np.sum(v * np.cos(th)) * h), float(np.sum(v * np.sin(th)) * h)
    dx, dy, dth = m.arc_increment(np.array([v]), np.array([w]), np.array([dt]))
    assert dth[0] == pytest.approx(w * dt, abs=1e-15)
    assert dx[0] == pytest.approx(x, abs=1e-6) and dy[0] == pytest.approx(y, abs=1e-6)


def test_robust_stats_count_outliers() -> None:
    rng = np.random.default_rng(0)
    e = np.concatenate([rng.normal(0.1, 0.5, 20_000), np.full(200, 40.0)])
    s = robust_stats(e)
    assert s.median == pytest.approx(0.1, abs=0.02)
    assert s.sigma == pytest.approx(0.5, rel=0.04)  # 1 % gross errors barely move it
    assert s.std > 3  # while the plain standard deviation is 8 times too large
    assert 200 <= s.outliers <= 200 + 0.01 * 20_000  # + about 0.27 % of the Gaussian ones


# ---- the synthetic dataset -------------------------------------------------------------------
def test_noise_model_recovers_known_sigmas() -> None:
    """3000 s of synthetic data: range/bearing sigma within 5 %, odometry rates within 15 %
    (the MAD estimate's standard error is about 1.2/sqrt(n): 0.6 % for 36k residuals, 2 % on
    sigma and 4 % on q for 3000 windows)."""
    cfg = sy.SyntheticConfig(duration_s=3000.0, seed=1, range_sigma_m=0.05,
                             bearing_sigma_rad=0.02, odometry_v_sigma_mps=0.02,
                             odometry_omega_sigma_radps=0.05)
    data = sy.as_data(sy.synthesize(cfg))
    mn = m.estimate_measurement_noise(data)
    assert mn.range_m.sigma == pytest.approx(0.05, rel=0.05)
    assert mn.bearing_rad.sigma == pytest.approx(0.02, rel=0.05)
    assert abs(mn.range_m.median) < 0.002 and abs(mn.bearing_rad.median) < 0.001
    assert mn.range_m.n > 30_000 and mn.no_truth == 0
    on = m.estimate_odometry_noise(data, 1.0)
    dt = cfg.odometry_period_ms / 1000
    qx, _qy, qt = on.rates
    assert on.windows > 2900
    assert qx == pytest.approx(cfg.odometry_v_sigma_mps**2 * dt, rel=0.15)
    assert qt == pytest.approx(cfg.odometry_omega_sigma_radps**2 * dt, rel=0.15)


def test_import_writes_every_topic(syn_log: tuple[Path, m.ImportReport], syn: sy.Synthetic
                                   ) -> None:
    out, rep = syn_log
    recs = list(read_messages(out))
    counts = Counter(r.topic for r in recs)
    assert counts == {"/odometry/wheels": syn.odo_t_ms.size - 1,
                      "/groundtruth/pose": syn.gt_t_ms.size,
                      "/perception/landmarks": np.unique(syn.meas_t_ms).size,
                      "/groundtruth/landmarks": 1, m.POINTS_TOPIC: 1}
    assert dict(counts) == rep.counts
    times = [r.log_time_ns for r in recs]
    assert times == sorted(times) and times[0] == syn.gt_t_ms[0] * 1_000_000
    assert all(r.publish_time_ns == r.log_time_ns for r in recs)
    meta = m.read_import_metadata(out)
    assert meta["source"] == "mrclam" and meta["mrclam.robot"] == "1"
    assert meta["skipped_lines"] == "0" and meta["observations.moving"] == "43"
    assert float(meta["noise.range.sigma_m"]) == rep.measurement_noise.range_m.sigma


def test_odometry_messages_hold_the_previous_lines_command(syn_log: tuple[Path, m.ImportReport],
                                                           syn: sy.Synthetic) -> None:
    out, rep = syn_log
    odo = [r.decode() for r in read_messages(out, topics=["/odometry/wheels"])]
    for k in (0, 1, 1000, len(odo) - 1):
        msg = odo[k]
        assert msg.stamp_ns == syn.odo_t_ms[k + 1] * 1_000_000
        assert (msg.v_mps, msg.omega_radps) == (syn.odo_v[k], syn.odo_w[k])
        dt = (syn.odo_t_ms[k + 1] - syn.odo_t_ms[k]) / 1000
        dx, dy, dth = m.arc_increment(syn.odo_v[k], syn.odo_w[k], dt)
        assert (msg.dx_m, msg.dy_m, msg.dtheta_rad) == (float(dx), float(dy), float(dth))
        assert msg.covariance == rep.odometry_noise.covariance(dt)
        assert msg.frame_counter == -1


def test_noise_free_odometry_increments_compose_to_the_truth(tmp_path: Path) -> None:
    """The message convention and the arc integration, checked end to end: with noise-free
    odometry the composed increments land on the truth after 60 s (the only error is the
    6-decimal rounding of omega in the file)."""
    syn = sy.synthesize(sy.SyntheticConfig(duration_s=60.0, seed=5, odometry_v_sigma_mps=0.0,
                                           odometry_omega_sigma_radps=0.0,
                                           groundtruth_offset_ms=0))
    d = sy.write_mrclam(tmp_path / "clean", syn)
    out = tmp_path / "clean.mcap"
    m.import_mrclam(d, 1, out)
    x = y = th = 0.0
    odo = [r.decode() for r in read_messages(out, topics=["/odometry/wheels"])]
    for o in odo[:-1]:  # to a stamp where the truth has a sample and the command holds
        c, s = math.cos(th), math.sin(th)
        x, y, th = x + c * o.dx_m - s * o.dy_m, y + s * o.dx_m + c * o.dy_m, th + o.dtheta_rad
    data = m.read_mrclam(d, 1)
    last = odo[-2].stamp_ns
    assert last in set(data.gt_t_ns.tolist())
    tx, ty, tth, ok = m.truth_at(data, np.array([last]))
    assert ok[0]
    assert math.hypot(x - tx[0], y - ty[0]) < 1e-4
    assert abs(float(m.wrap_angle(np.array(th - tth[0])))) < 1e-4


def test_observations_moving_flag_labels_and_covariance(syn_log: tuple[Path, m.ImportReport],
                                                        syn: sy.Synthetic) -> None:
    out, rep = syn_log
    obs = [o for r in read_messages(out, topics=["/perception/landmarks"])
           for o in r.decode().observations]
    assert len(obs) == syn.meas_t_ms.size
    moving = [o for o in obs if o.moving]
    assert len(moving) == syn.moving_measurements == rep.moving == 43
    assert {o.true_id for o in moving} == {2}
    assert all(o.label == "robot 2 (barcode 14)" for o in moving)
    assert all(6 <= o.true_id <= 20 and o.label == f"barcode {sy.BARCODES[o.true_id]}"
               for o in obs if not o.moving)
    assert [o.true_id for o in obs] == syn.meas_subject.tolist()
    s = rep.measurement_noise
    assert all(o.covariance == (s.range_m.sigma**2, 0.0, 0.0, s.bearing_rad.sigma**2)
               for o in obs)
    assert s.moving == 43 and s.range_m.n == len(obs) - 43


def test_truth_landmarks_scene_and_points(syn_log: tuple[Path, m.ImportReport],
                                          syn: sy.Synthetic) -> None:
    import struct

    out, _rep = syn_log
    (scene,) = [r.decode() for r in read_messages(out, topics=["/groundtruth/landmarks"])]
    got = {e.id: (e.spheres[0].pose.position.x, e.spheres[0].pose.position.y,
                  {kv.key: kv.value for kv in e.metadata}["true_id"]) for e in scene.entities}
    assert got == {f"landmark/{s}": (x, y, str(s)) for s, (x, y) in syn.landmarks.items()}
    (cloud,) = [r.decode() for r in read_messages(out, topics=[m.POINTS_TOPIC])]
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "true_id"]
    pts = list(struct.iter_unpack("<fffI", cloud.data))
    assert [p[3] for p in pts] == list(syn.landmarks)
    assert all(abs(p[0] - syn.landmarks[p[3]][0]) < 1e-6 for p in pts)


def test_two_imports_are_byte_identical(syn_dir: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(a)]) == 0
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()


def test_cli_summary(syn_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s.mcap"
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert re.search(r"\n  /odometry/wheels +6000  one per odometry line after the first\n", text)
    assert "43 moving (robot 2: 43)" in text
    r_sigma = re.search(r"\n  range +sigma ([0-9.]+) m ", text)
    b_sigma = re.search(r"\n  bearing +sigma ([0-9.]+) rad ", text)
    assert r_sigma and float(r_sigma[1]) == pytest.approx(0.05, rel=0.1)
    assert b_sigma and float(b_sigma[1]) == pytest.approx(0.02, rel=0.1)
    assert "windows of 1 s" in text


def test_existing_output_and_input_as_output_are_refused(
        syn_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o.mcap"
    out.write_bytes(b"keep")
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err and out.read_bytes() == b"keep"
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(out),
                 "--force"]) == 0
    target = syn_dir / "Barcodes.dat"
    before = target.read_bytes()
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(target),
                 "--force"]) == 2
    assert "is the input file" in capsys.readouterr().err and target.read_bytes() == before


# ---- bad input -------------------------------------------------------------------------------
ODO, MEAS, GT = "Robot1_Odometry.dat", "Robot1_Measurement.dat", "Robot1_Groundtruth.dat"
L = HEADER_LINES + 5  # the fifth data line


def _bad_cases() -> list[tuple[str, str, int, str, str]]:
    """(id, file, line, new text (``{prev}`` = the line's time field), error text)."""
    return [
        ("odo-fields", ODO, L, "1248444187.156 0.1", "2 fields, expected 3 (time, v, omega)"),
        ("odo-not-number", ODO, L, "{t} abc 0.1", "forward velocity 'abc' is not a number"),
        ("odo-nan", ODO, L, "{t} nan 0.1", "forward velocity 'nan' is not a finite number"),
        ("odo-inf", ODO, L, "{t} 0.1 -inf", "angular velocity '-inf' is not a finite number"),
        ("odo-backwards", ODO, L, "1248444100.000 0.1 0.1", "time goes backwards"),
        ("gt-nan", GT, L, "{t} NaN 0.0 0.0", "x 'NaN' is not a finite number"),
        ("gt-repeated", GT, L, "{p} 0.0 0.0 0.0", "time does not increase"),
        ("gt-fields", GT, L, "{t} 0.0 0.0 0.0 7", "5 fields, expected 4"),
        ("meas-unknown-barcode", MEAS, L, "{t} 99 1.0 0.1", "unknown barcode 99"),
        ("meas-barcode-float", MEAS, L, "{t} 14.0 1.0 0.1", "barcode '14.0' is not a whole"),
        ("meas-backwards", MEAS, L, "1248444100.000 14 1.0 0.1", "time goes backwards"),
        ("meas-negative-range", MEAS, L, "{t} 63 -1.0 0.1", "range -1.0 is negative"),
        ("meas-bearing", MEAS, L, "{t} 63 1.0 4.0", "bearing 4.0 is outside [-pi, pi]"),
        ("meas-time-text", MEAS, L, "12a.5 63 1.0 0.1", "time '12a.5' is not a number"),
        ("meas-time-ns", MEAS, L, "{t}0000001 63 1.0 0.1", "more than 9 decimals"),
        ("barcodes-twice", "Barcodes.dat", HEADER_LINES + 2, "  1 \t 77",
         "subject 1 listed twice"),
        ("landmark-is-robot", "Landmark_Groundtruth.dat", HEADER_LINES + 1,
         "  3 \t 1.0 \t 1.0 \t 0.0 \t 0.0", "subject 3 is a robot (1-5), not a landmark"),
        ("landmark-nan", "Landmark_Groundtruth.dat", HEADER_LINES + 1,
         "  6 \t nan \t 1.0 \t 0.0 \t 0.0", "x 'nan' is not a finite number"),
    ]


@pytest.mark.parametrize("case", _bad_cases(), ids=lambda c: c[0])
def test_malformed_line_is_one_line_with_file_and_line(
        case: tuple[str, str, int, str, str], syn_dir: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    _id, name, line, text, reason = case
    path = syn_dir / name
    t = _line(path, line).split()[0]
    prev = _line(path, line - 1).split()[0]
    _replace_line(path, line, text.format(t=t, p=prev))
    with pytest.raises(DatasetLineError) as err:
        m.read_mrclam(syn_dir, 1)
    assert (err.value.path, err.value.line) == (path, line)
    assert reason in err.value.reason
    out = tmp_path / "x.mcap"
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"hil: error: {path}:{line}: ")
    assert reason in lines[0]
    assert not out.exists() and not list(tmp_path.glob(".x.mcap*"))


def test_not_utf8_names_the_line(syn_dir: Path) -> None:
    path = syn_dir / ODO
    data = path.read_bytes().split(b"\n")
    data[9] = b"\xff\xfe"
    path.write_bytes(b"\n".join(data))
    with pytest.raises(DatasetLineError, match=r"Robot1_Odometry.dat:10: not UTF-8 text"):
        m.read_mrclam(syn_dir, 1)


def test_windows_text_bom_and_crlf_read_as_the_original(syn_dir: Path, tmp_path: Path) -> None:
    """Files saved by a Windows editor: a UTF-8 byte-order mark before the header's '#' and
    CRLF line ends. The same import as the original (the BOM made line 1 a bad data line)."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(a)]) == 0
    for path in syn_dir.iterdir():
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(b)]) == 0
    assert [(r.topic, r.log_time_ns, r.data) for r in read_messages([a])] == \
        [(r.topic, r.log_time_ns, r.data) for r in read_messages([b])]


@pytest.mark.parametrize("name", [ODO, MEAS, GT, "Landmark_Groundtruth.dat", "Barcodes.dat"])
def test_missing_file(name: str, syn_dir: Path, tmp_path: Path,
                      capsys: pytest.CaptureFixture[str]) -> None:
    (syn_dir / name).unlink()
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o",
                 str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hil: error: {syn_dir / name}: missing (an MRCLAM dataset has Barcodes.dat, "
                   "Landmark_Groundtruth.dat and RobotN_{Odometry,Measurement,Groundtruth}.dat)"]


@pytest.mark.parametrize("robot, text", [
    ("3", "no robot 3 (no Robot3_*.dat; robots there: 1)"),
    ("7", "robot 7: MRCLAM's robots are 1 to 5"),
    ("0", "argument --robot: must be >= 1, got 0"),
])
def test_wrong_robot(robot: str, text: str, syn_dir: Path, tmp_path: Path,
                     capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(["import", "mrclam", str(syn_dir), "--robot", robot, "-o",
                     str(tmp_path / "x.mcap")])
    except SystemExit as exc:  # a usage error, from argparse
        code = int(exc.code or 0)
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0]


def test_missing_directory_empty_and_header_only_files(syn_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetFileError, match="no such directory"):
        m.find_files(tmp_path / "nope", 1)
    with pytest.raises(DatasetFileError, match="not a directory"):
        m.find_files(syn_dir / ODO, 1)
    (syn_dir / GT).write_text("")
    with pytest.raises(DatasetFileError, match=r"Groundtruth.dat: empty file"):
        m.read_mrclam(syn_dir, 1)
    (syn_dir / GT).write_text(sy.HEADER)
    with pytest.raises(DatasetFileError, match=r"Groundtruth.dat: no data lines"):
        m.read_mrclam(syn_dir, 1)


@pytest.mark.parametrize("duration_s, what", [(1.0, "range and bearing"), (3.0, "odometry")])
def test_too_little_truth_for_a_noise_estimate(duration_s: float, what: str, tmp_path: Path
                                               ) -> None:
    syn = sy.synthesize(sy.SyntheticConfig(duration_s=duration_s, seed=2))
    d = sy.write_mrclam(tmp_path / "short", syn)
    with pytest.raises(NoiseEstimateError, match=f"cannot estimate the {what} noise"):
        m.import_mrclam(d, 1, tmp_path / "short.mcap")
    assert not (tmp_path / "short.mcap").exists()


def test_skip_bad_lines_counts_and_prints_every_skip(
        syn_dir: Path, syn: sy.Synthetic, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    _replace_line(syn_dir / ODO, L, "1248444187.156 0.1")
    _replace_line(syn_dir / MEAS, L, _line(syn_dir / MEAS, L).split()[0] + " 99 1.0 0.1")
    _replace_line(syn_dir / GT, L + 1, "nan 0 0 0")
    out = tmp_path / "t.mcap"
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "-o", str(out),
                 "--skip-bad-lines"]) == 0
    text = capsys.readouterr().out
    assert "skipped 3 bad line(s)" in text
    for name, line in ((ODO, L), (MEAS, L), (GT, L + 1)):
        assert f"  {name}:{line}: " in text
    meta = m.read_import_metadata(out)
    assert meta["skipped_lines"] == "3"
    assert meta["skipped.0"] == f"{ODO}:{L}: 2 fields, expected 3 (time, v, omega)"
    assert meta["skipped.2"].startswith(f"{MEAS}:{L}: unknown barcode 99")
    counts = Counter(r.topic for r in read_messages(out))
    assert counts["/odometry/wheels"] == syn.odo_t_ms.size - 2
    assert counts["/groundtruth/pose"] == syn.gt_t_ms.size - 1
    assert meta[f"mrclam.data_lines.{MEAS}"] == str(syn.meas_t_ms.size - 1)


# ---- Dataset6 (realdata) -------------------------------------------------------------------
def _slice(shared: Path, dst: Path, robot: int, lines: dict[str, int]) -> Path:
    src = shared / "mrclam" / "Dataset6"
    dst.mkdir()
    for name in ("Barcodes.dat", "Landmark_Groundtruth.dat"):
        shutil.copy(src / name, dst / name)
    for kind, n in lines.items():
        name = f"Robot{robot}_{kind}.dat"
        with (src / name).open() as f:
            (dst / name).write_text("".join(next(f) for _ in range(n)))
    return dst


SLICE = {"Odometry": 3000, "Groundtruth": 4000, "Measurement": 300}


def test_robot1_slice(shared_data: Path, tmp_path: Path) -> None:
    d = _slice(shared_data, tmp_path / "Dataset6", 1, SLICE)
    out = tmp_path / "r1.mcap"
    rep = m.import_mrclam(d, 1, out)
    meas = [ln.split() for ln in (d / MEAS).read_text().splitlines() if not ln.startswith("#")]
    robots = [int(f[1]) for f in meas if int(f[1]) in ROBOT_BARCODES]
    obs = [o for r in read_messages(out, topics=["/perception/landmarks"])
           for o in r.decode().observations]
    assert len(obs) == len(meas) == 296
    assert sum(o.moving for o in obs) == len(robots) == rep.moving == 31
    assert rep.counts["/odometry/wheels"] == 2995 and rep.counts["/groundtruth/pose"] == 3996
    assert rep.odometry_noise.windows == 47
    assert rep.measurement_noise.no_truth > 0  # the measurements after the sliced truth ends
    assert rep.measurement_noise.range_m.n + rep.measurement_noise.no_truth == 296 - 31
    again = tmp_path / "again.mcap"
    m.import_mrclam(d, 1, again)
    assert out.read_bytes() == again.read_bytes()


def test_dataset6_robot1_has_one_unknown_barcode(shared_data: Path) -> None:
    d = shared_data / "mrclam" / "Dataset6"
    with pytest.raises(DatasetLineError) as err:
        m.read_mrclam(d, 1)
    assert err.value.line == 1098 and "unknown barcode 43" in str(err.value)
    assert str(err.value).endswith("(--skip-bad-lines skips and counts such lines)")


@pytest.mark.parametrize("robot, figures", [
    # (observations, moving, range sigma, range median, bearing sigma, q_x, q_theta, windows)
    (1, (1941, 407, 0.07859, 0.03846, 0.01088, 3.586e-05, 1.752e-04, 757)),
    (2, (4031, 792, 0.1793, 0.03021, 0.009270, 6.091e-05, 3.392e-04, 886)),
])
def test_dataset6_figures_in_the_docs(robot: int, figures: tuple[float, ...], shared_data: Path,
                                      tmp_path: Path) -> None:
    """The figures docs/datasets.md gives for Dataset6 robots 1 and 2."""
    out = tmp_path / f"r{robot}.mcap"
    rep = m.import_mrclam(shared_data / "mrclam" / "Dataset6", robot, out, skip_bad_lines=True)
    n_obs, n_moving, r_sig, r_med, b_sig, qx, qt, windows = figures
    mn, on = rep.measurement_noise, rep.odometry_noise
    assert (rep.observations, rep.moving, on.windows) == (n_obs, n_moving, windows)
    assert len(rep.skipped) == (1 if robot == 1 else 0)
    assert mn.range_m.sigma == pytest.approx(r_sig, rel=1e-3)
    assert mn.range_m.median == pytest.approx(r_med, rel=1e-3)
    assert mn.bearing_rad.sigma == pytest.approx(b_sig, rel=1e-3)
    assert on.rates[0] == pytest.approx(qx, rel=1e-3)
    assert on.rates[2] == pytest.approx(qt, rel=1e-3)


# ---- the first seconds only ------------------------------------------------------------------
def test_duration_keeps_the_first_seconds_with_the_whole_noise_model(
        syn_log: tuple[Path, m.ImportReport], syn_dir: Path, tmp_path: Path) -> None:
    _, whole = syn_log
    out = tmp_path / "cut.mcap"
    rep = m.import_mrclam(syn_dir, 1, out, duration_s=20.0)
    assert rep.start_ns == whole.start_ns
    assert rep.end_ns < whole.start_ns + 20_000_000_000 <= rep.end_ns + 10_000_000
    # the noise model is that of the whole recording
    assert rep.measurement_noise == whole.measurement_noise
    assert rep.odometry_noise == whole.odometry_noise
    assert rep.metadata["mrclam.duration_s"] == "20.0"
    assert whole.metadata["mrclam.duration_s"] == "all"
    stamps: dict[str, list[int]] = {}
    with read_messages(out) as stream:
        for rec in stream:
            stamps.setdefault(rec.topic, []).append(rec.log_time_ns)
    assert {t: len(v) for t, v in stamps.items()} == {
        k: v for k, v in rep.counts.items()}
    assert max(max(v) for v in stamps.values()) < whole.start_ns + 20_000_000_000
    data = m.read_mrclam(syn_dir, 1)
    end = whole.start_ns + 20_000_000_000
    assert rep.counts["/odometry/wheels"] == int((data.odo_t_ns < end).sum()) - 1 > 1500
    assert rep.counts["/perception/landmarks"] == np.unique(data.meas_t_ns[
        data.meas_t_ns < end]).size
    assert rep.counts["/odometry/wheels"] < whole.counts["/odometry/wheels"]


@pytest.mark.parametrize(("duration_s", "text"), [
    (0.0, "must be a positive number of seconds"),
    (0.005, "robot 1: the first 0.005 s hold 0 odometry lines, 1 true poses and 0 "
            "measurements (at least 2, 1 and 1 are needed)")])
def test_too_short_a_duration_is_one_error(duration_s: float, text: str, syn_dir: Path,
                                           tmp_path: Path) -> None:
    with pytest.raises(m.DatasetError, match=re.escape(text)):
        m.import_mrclam(syn_dir, 1, tmp_path / "x.mcap", duration_s=duration_s)
    assert not (tmp_path / "x.mcap").exists()


def test_cli_duration(syn_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.mcap"
    assert main(["import", "mrclam", str(syn_dir), "--robot", "1", "--duration-s", "10",
                 "-o", str(out)]) == 0
    text = capsys.readouterr().out
    wheels = re.search(r"\n  /odometry/wheels +(\d+)  ", text)
    assert wheels and 900 < int(wheels[1]) < 1000
    assert m.read_import_metadata(out)["mrclam.duration_s"] == "10.0"
    with pytest.raises(SystemExit) as exc:  # argparse: a usage error
        main(["import", "mrclam", str(syn_dir), "--robot", "1", "--duration-s", "0",
              "-o", str(tmp_path / "z.mcap")])
    assert exc.value.code == 2
    assert "argument --duration-s: must be > 0, got 0" in capsys.readouterr().err
    assert not (tmp_path / "z.mcap").exists()


def test_unknown_barcode_kept_unlabelled(syn_dir: Path, tmp_path: Path) -> None:
    """--unknown-barcodes unlabelled: the measurement stays, without a true id, counted; the
    noise model does not use it; by default the same line is an error."""
    meas = syn_dir / "Robot1_Measurement.dat"
    no = HEADER_LINES + 5
    fields = _line(meas, no).split()
    before = m.read_mrclam(syn_dir, 1)
    _replace_line(meas, no, " ".join([fields[0], "99", *fields[2:]]))
    with pytest.raises(m.DatasetLineError, match=f":{no}: unknown barcode 99"):
        m.import_mrclam(syn_dir, 1, tmp_path / "strict.mcap")
    out = tmp_path / "u.mcap"
    rep = m.import_mrclam(syn_dir, 1, out, unknown_barcodes="unlabelled")
    assert (rep.unlabelled, rep.observations) == (1, before.meas_subject.size)
    assert rep.metadata["observations.unlabelled"] == "1"
    assert rep.measurement_noise.range_m.n == m.estimate_measurement_noise(
        before).range_m.n - (0 if before.meas_moving[no - HEADER_LINES - 1] else 1)
    seen = []
    with read_messages(out, topics=["/perception/landmarks"]) as stream:
        for rec in stream:
            seen += [o for o in rec.decode().observations if o.label == "barcode 99 (unknown)"]
    assert len(seen) == 1 and seen[0].true_id is None and not seen[0].moving
    assert seen[0].range_m == pytest.approx(float(fields[2]))
