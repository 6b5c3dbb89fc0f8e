"""The package's entry points: each importable from ``auv_excite``, each with an example
in its docstring that runs (doctest), and ``auv-excite --version``."""

import doctest
import subprocess
import sys

import pytest

import auv_excite


def test_version_comes_from_the_installed_metadata():
    from importlib.metadata import version

    assert auv_excite.__version__ == version("auv-excite")
    out = subprocess.run([sys.executable, "-m", "auv_excite", "--version"],
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    assert out.strip() == f"auv-excite {auv_excite.__version__}"


def test_importing_the_package_loads_no_jax():
    code = "import sys, auv_excite; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr


def test_an_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        auv_excite.nope  # noqa: B018


ENTRY_POINTS = [n for n in auv_excite.__all__ if n != "__version__"]


@pytest.mark.parametrize("name", ENTRY_POINTS)
def test_each_entry_point_has_an_example_that_runs(name):
    obj = getattr(auv_excite, name)
    if isinstance(obj, type):  # a class: its example is with the function that takes it
        assert obj.__doc__, name
        return
    tests = doctest.DocTestFinder(recurse=False).find(
        obj, name, globs=vars(sys.modules[obj.__module__]).copy()
    )
    examples = sum(len(t.examples) for t in tests)
    assert examples >= 2, f"{name} has no example in its docstring"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for t in tests:
        runner.run(t)
    assert runner.failures == 0, f"{name}: {runner.failures} of {examples} examples failed"
