"""Shared fixtures: test URDFs and models."""

from pathlib import Path

import pytest

from almega_fto_ros.core.model import RobotModel

DATA = Path(__file__).resolve().parent / 'data'
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def planar2() -> RobotModel:
    """The two-link planar test arm (vertical plane, gravity acts)."""
    return RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'elbow'])


@pytest.fixture(params=['planar2', 'almega16_3axis', 'almega16'])
def any_model(request) -> RobotModel:
    """Each model the package must handle: a foreign URDF, the 3-axis and 6-axis Almega."""
    if request.param == 'planar2':
        return RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'elbow'])
    return RobotModel.from_name(request.param)
