"""The API defects of issue 9 section 6, each with the behaviour it has now: a typed error
naming the argument, or a documented acceptance. And the public ``from slam import ...``."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

import slam
from slam.association import Scan, make_associator
from slam.association.prediction import CHI2_2_AUGMENT, CHI2_2_GATE, predict_landmarks
from slam.association.settings import AssociationSettings, AssociationSettingsError
from slam.ekf import EkfSlam
from slam.errors import CovarianceError, ModelError
from slam.models import BicycleModel, OdometryIncrementModel, RangeBearingModel, SensorFov

R = np.diag([0.01, 1e-4])


# ---- Scan -------------------------------------------------------------------------------
def test_scan_takes_a_list_and_an_empty_list() -> None:
    scan = Scan(z=[[5.0, 0.1], [7.0, -0.2]], noise_cov=R.tolist(), true_ids=[3, 4])
    assert scan.z.shape == (2, 2) and scan.z.dtype == float and scan.size == 2
    assert scan.true_ids == (3, 4) and scan.noise_cov.shape == (2, 2)
    assert Scan(z=[], noise_cov=R).z.shape == (0, 2)


def test_a_single_observation_of_shape_2_is_refused() -> None:
    one = r"Scan.z must have shape \(m, 2\), got \(2,\).*\[\[a, b\]\]"
    with pytest.raises(ModelError, match=one):
        Scan(z=np.array([5.0, 0.1]), noise_cov=R)
    with pytest.raises(ModelError, match=r"Scan.z must have shape"):
        Scan(z=np.zeros((3, 3)), noise_cov=R)


def test_a_nan_measurement_is_refused_by_index() -> None:
    with pytest.raises(ModelError, match=r"Scan.z\[1\] is not finite"):
        Scan(z=[[5.0, 0.1], [math.nan, 0.2]], noise_cov=R)


def test_a_covariance_that_is_not_positive_definite_is_refused_by_index() -> None:
    covs = np.stack([R, np.diag([0.01, -1e-4]), R])
    with pytest.raises(CovarianceError, match=r"Scan.noise_cov\[1\] is not positive definite"):
        Scan(z=np.ones((3, 2)), noise_cov=covs)
    with pytest.raises(CovarianceError, match=r"Scan.noise_cov is not positive definite"):
        Scan(z=np.ones((3, 2)), noise_cov=np.zeros((2, 2)))
    with pytest.raises(CovarianceError, match=r"not symmetric"):
        Scan(z=np.ones((1, 2)), noise_cov=[[0.01, 0.001], [0.0, 1e-4]])
    with pytest.raises(ModelError, match=r"noise_cov must have shape \(2, 2\) or \(3, 2, 2\)"):
        Scan(z=np.ones((3, 2)), noise_cov=np.stack([R, R]))
    with pytest.raises(ModelError, match="2 ids for 3 observations"):
        Scan(z=np.ones((3, 2)), noise_cov=R, true_ids=(1, 2))


# ---- the filter ---------------------------------------------------------------------------
def test_a_zero_initial_pose_covariance_is_an_anchor() -> None:
    """The first pose exactly known: accepted (positive semi-definite), and the filter is sound
    with it: augment, update before any motion, predict, update again."""
    ekf = EkfSlam(np.zeros(3), np.zeros((3, 3)), BicycleModel(4.0), RangeBearingModel())
    ekf.augment(np.array([[10.0, 0.0], [8.0, 0.5]]), R)
    ekf.check_covariance()
    ekf.update(np.array([[10.05, 0.001]]), R, [0])
    np.testing.assert_array_equal(ekf.pose, np.zeros(3))  # an anchored pose does not move
    np.testing.assert_array_equal(ekf.pose_cov, np.zeros((3, 3)))
    assert ekf.landmark_cov(0)[0, 0] == pytest.approx(0.005)  # two equal measurements fused
    ekf.predict(np.array([3.0, 0.0]), np.diag([0.09, 0.0027]), 0.025)
    ekf.update(np.array([[9.97, 0.0], [7.95, 0.51]]), R, [0, 1])
    ekf.check_covariance()
    assert np.all(np.linalg.eigvalsh(ekf.P) > 0)
    with pytest.raises(CovarianceError, match="not positive semi-definite"):
        EkfSlam(np.zeros(3), np.diag([1.0, -1e-3, 1.0]), BicycleModel(4.0), RangeBearingModel())


def test_predict_without_dt_for_odometry_increments_only() -> None:
    inc = EkfSlam(np.zeros(3), np.eye(3) * 1e-4, OdometryIncrementModel(), RangeBearingModel())
    inc.predict(np.array([0.1, 0.0, 0.01]), np.eye(3) * 1e-6)
    np.testing.assert_allclose(inc.pose, [0.1, 0.0, 0.01])
    bike = EkfSlam(np.zeros(3), np.eye(3) * 1e-4, BicycleModel(4.0), RangeBearingModel())
    with pytest.raises(ModelError, match="BicycleModel.predict needs dt_s"):
        bike.predict(np.array([3.0, 0.0]), np.eye(2) * 1e-3)
    with pytest.raises(ModelError, match="control_cov must be finite"):
        bike.predict(np.array([3.0, 0.0]), np.diag([math.nan, 1.0]), 0.025)


# ---- association settings -----------------------------------------------------------------
def test_gates_are_probabilities_with_one_name_each() -> None:
    s = AssociationSettings()
    assert (s.gate_p, s.augment_p, s.joint_p) == (0.99, 0.999, 0.99)
    assert s.gate == CHI2_2_GATE and s.augment_gate == CHI2_2_AUGMENT
    with pytest.raises(TypeError, match=r"'gate'.*use gate_p"):
        make_associator("nn", gate=0.99)
    with pytest.raises(TypeError, match=r"'augment_gate'.*use augment_p"):
        make_associator("jcbb", augment_gate=13.8)
    with pytest.raises(AssociationSettingsError, match=r"gate_p must be a probability"):
        make_associator("nn", gate_p=9.21)
    with pytest.raises(AssociationSettingsError, match=r"augment_p .* must be >= gate_p"):
        make_associator("nn", gate_p=0.999, augment_p=0.99)
    assert make_associator("nn", gate_p=0.95).settings.gate == pytest.approx(5.9915, abs=1e-4)


def test_one_node_budget_name_for_jcbb_and_lsda() -> None:
    assert make_associator("jcbb", node_budget=50).settings.node_budget == 50
    assert make_associator("lsda", node_budget=50).settings.node_budget == 50
    with pytest.raises(TypeError, match=r"'jcbb_node_budget'.*use node_budget"):
        make_associator("lsda", jcbb_node_budget=50)
    with pytest.raises(TypeError, match="node_budget"):
        make_associator("nn", node_budget=50)  # nn has no joint search
    with pytest.raises(AssociationSettingsError, match="node_budget must be an integer >= 1"):
        make_associator("jcbb", node_budget=0)


def test_fov_none_means_no_field_of_view_everywhere() -> None:
    """``fov=None``: every landmark is predicted, in make_associator as in predict_landmarks;
    the default is SensorFov() (30 m, front half-plane)."""
    ekf = EkfSlam(np.zeros(3), np.eye(3) * 1e-4, BicycleModel(4.0), RangeBearingModel())
    ekf.augment(np.array([[10.0, 0.0], [10.0, math.pi]]), R)  # ahead, and behind
    assert make_associator("nn").settings.fov == SensorFov()
    assert make_associator("nn", fov=None).settings.fov is None
    behind = Scan(z=[[10.0, math.pi - 0.001]], noise_cov=R)
    assert make_associator("nn").associate(ekf, behind).diagnostics.n_predicted == 1
    res = make_associator("nn", fov=None).associate(ekf, behind)
    assert res.diagnostics.n_predicted == 2 and res.pairs == [(0, 1)]
    assert predict_landmarks(ekf, None).size == 2
    assert predict_landmarks(ekf, SensorFov()).size == 1


# ---- the public API -----------------------------------------------------------------------
def test_from_slam_import_the_filter_models_associators_runner_scorer() -> None:
    from slam import EkfSlam as E
    from slam import (
        LandmarkManagement,
        MotionStep,
        ObservationSet,
        SlamRunner,
        score_run,
    )
    from slam import OdometryIncrementModel as O
    from slam import make_associator as m

    assert E is EkfSlam and O is OdometryIncrementModel and m is make_associator
    assert callable(score_run) and SlamRunner and MotionStep and ObservationSet
    assert LandmarkManagement().confirm_hits == 2
    assert sorted(slam.__all__) == sorted(slam._EXPORTS)
    for name in slam.__all__:
        assert getattr(slam, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = slam.nope  # type: ignore[attr-defined]


def test_import_slam_errors_stays_cheap() -> None:
    code = "import sys, slam.errors; print('numpy' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", "False"]
