"""Fixtures shared by the test modules: the shipped vehicle's models, built once per module.

A module that needs something else under the same name (an experiment, say) defines its
own fixture, which takes precedence over these.
"""

import sys

import pytest

from auv_excite.models import build_model


@pytest.fixture(scope="module")
def sway():
    return build_model("sway")


@pytest.fixture(scope="module")
def sixdof():
    return build_model("6dof")


@pytest.fixture
def review_spy(tmp_path, monkeypatch):
    """A real :class:`auv_excite.middleware.review.ReviewLog` (in every module that imported
    it) that keeps what it accepted: ``events`` (the text of trial and
    estimate events) and ``samples`` (entity path -> [(t, value)]). ``review_spy.made``
    lists the instances."""
    import auv_excite.middleware.nodes.identifier  # noqa: F401  (the users of ReviewLog
    import auv_excite.middleware.replay  # noqa: F401  are imported before it is patched)
    import auv_excite.middleware.review as review_module

    base = review_module.ReviewLog

    class Spy(base):
        made: list = []

        def __init__(self, rrd_path=None, **kwargs):
            kwargs.setdefault("flush_period", 1e9)
            super().__init__(tmp_path / f"spy{len(Spy.made)}.rrd", **kwargs)
            self.events, self.samples = [], {}
            log = self.rec.log

            def spy_log(path, entity, *args, **kw):
                if path == "events":
                    self.events.append(str(entity.text.as_arrow_array()[0]))
                return log(path, entity, *args, **kw)

            self.rec.log = spy_log
            Spy.made.append(self)

        def _add(self, path, t, value):
            self.samples.setdefault(path, []).append((t, value))
            super()._add(path, t, value)

    # every module that bound the name at import (replay, the identifier node) gets the spy
    for name, module in list(sys.modules.items()):
        if name.startswith("auv_excite") and getattr(module, "ReviewLog", None) is base:
            monkeypatch.setattr(module, "ReviewLog", Spy)
    return Spy
