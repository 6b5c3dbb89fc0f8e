"""Fixtures shared by the test modules: the shipped vehicle's models, built once per module.

A module that needs something else under the same name (an experiment, say) defines its
own fixture, which takes precedence over these.
"""

import pytest

from auv_excite.models import build_model


@pytest.fixture(scope="module")
def sway():
    return build_model("sway")


@pytest.fixture(scope="module")
def sixdof():
    return build_model("6dof")
