"""Pose sources: orientation handling, optional drivers, the mock motion-capture backend."""

from __future__ import annotations

import builtins
import math

import numpy as np
import pytest

from omniadrc.link import sources
from omniadrc.link.errors import MissingExtraError


@pytest.mark.parametrize("psi", [0.0, 0.3, -2.0, 3.1])
def test_quaternion_order_is_found_from_the_rotation_matrix(psi):
    # a yaw psi with some roll and pitch
    r = np.array(
        [[math.cos(psi), -math.sin(psi), 0.0], [math.sin(psi), math.cos(psi), 0.0], [0, 0, 1]]
    )
    w, z = math.cos(psi / 2), math.sin(psi / 2)
    assert np.allclose(sources.rotation_from_quaternion_wxyz(w, 0, 0, z), r)
    xyzw, wxyz = [0.0, 0.0, z, w], [w, 0.0, 0.0, z]
    if abs(z) > 1e-3 and abs(w) > 1e-3:
        assert sources.quaternion_order(xyzw, r) == "xyzw"
        assert sources.quaternion_order(wxyz, r) == "wxyz"
    assert sources.yaw_from_quaternion(xyzw, "xyzw") == pytest.approx(psi)
    assert sources.yaw_from_quaternion(wxyz, "wxyz") == pytest.approx(psi)


def test_inconsistent_rotation_data_is_an_error():
    with pytest.raises(ValueError, match="neither component order"):
        sources.quaternion_order([0.0, 0.0, 0.0, 1.0], np.diag([1.0, -1.0, -1.0]) * 0.5)


def test_missing_driver_names_the_extra(monkeypatch):
    real_import = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "pyvicon_datastream":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(MissingExtraError, match=r"pip install 'omniadrc\[vicon\]'"):
        sources.ViconSource("127.0.0.1", "robot")


def test_mock_mocap_source_gives_the_pose_and_occlusion():
    pytest.importorskip("motioncapture")
    src = sources.MocapSource("mock", "robot", mock_pose=(0.55, 0.061, math.pi / 2),
                              mock_rate=200)
    s = src.next_sample()
    assert s.valid and (s.x, s.y) == pytest.approx((0.55, 0.061), abs=1e-6)
    assert s.psi == pytest.approx(math.pi / 2, abs=1e-6)
    other = sources.MocapSource("mock", "ghost", mock_bodies="robot(0,0,0,1,0,0,0)")
    assert not other.next_sample().valid
    with pytest.raises(ValueError, match="--system"):
        sources.MocapSource("kinect", "robot")
