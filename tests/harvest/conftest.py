"""Fixtures of the harvest tests."""

import pytest

from .scenes import Scene, camera, make_scene


@pytest.fixture
def scene() -> Scene:
    return make_scene()


@pytest.fixture(name="camera")
def camera_fixture():
    return camera()
