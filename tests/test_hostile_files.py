"""Hostile input files: whatever a profile, vehicle or measurement file holds, reading it
gives the object or an :class:`~auv_excite.core.errors.AuvExciteError` (exit 2, one line), never
another exception.

The documents are generated (hypothesis): random JSON values, deep nesting, integers far
beyond 2^63, NaN and Infinity literals, floats written as integers and integers as floats,
and random values put at random places of a valid document.
"""

import functools
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from auv_excite.cli.main import main
from auv_excite.core.errors import AuvExciteError, ProfileError
from auv_excite.identification.estimation import MEASUREMENT_FORMAT, load_measurement
from auv_excite.models.vehicle import Vehicle, load_vehicle
from auv_excite.models.vehicles import shipped_path
from auv_excite.signals.profiles import FORMAT, Profile, load_profile

SHIPPED_TOML = shipped_path("hydrolab300").read_text(encoding="utf-8")
N = 8  # samples of the generated profiles
OUTPUTS = ("v", "vdot")  # the sway model's outputs

# hypothesis writes one file per example into one folder (tmp_path is per test, not per example)
SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _profile_doc() -> dict:
    return {
        "format": FORMAT,
        "name": "hostile",
        "model": "sway",
        "vehicle": "hydrolab300",
        "sample_period": 0.05,
        "channels": ["delta_r"],
        "units": ["rad"],
        "t": [0.05 * i for i in range(N)],
        "u": [[0.01 * (i % 3)] for i in range(N)],
        "aprbs": {"levels": [0.0, 0.01]},
        "design": {"seed": 1},
    }


def _measurement_doc() -> dict:
    return {
        "format": MEASUREMENT_FORMAT,
        "outputs": list(OUTPUTS),
        "t": [0.05 * i for i in range(N)],
        "z": [[0.001 * i, 0.01] for i in range(N)],
    }


# --- hostile JSON values ------------------------------------------------------------------

_BIG_INTS = st.one_of(
    st.integers(),
    st.integers(min_value=2**63 - 2, max_value=2**64 + 2),
    st.integers(min_value=-(2**64), max_value=-(2**63) + 2),
    st.integers(min_value=20, max_value=4300).map(lambda n: int("9" * n)),
)
_FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1.7976931348623157e308, 5e-324, 0.0, -0.0, 5.0, 1e16]),
)
_LEAVES = st.one_of(
    st.none(),
    st.booleans(),
    _BIG_INTS,
    _FLOATS,
    st.text(max_size=20),
    st.sampled_from(["sway", "6dof", "hydrolab300", "delta_r", "rad", FORMAT, "x" * 100_000]),
)
JSON_VALUES = st.recursive(
    _LEAVES,
    lambda inner: st.one_of(
        st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=8), inner, max_size=6)
    ),
    max_leaves=30,
)


def _dumps(value) -> str:
    """JSON text of ``value``; NaN and infinities as the NaN / Infinity literals that are not
    JSON (what other writers produce)."""
    return json.dumps(value, allow_nan=True)


def _nested(depth: int, open_: str = "[", close: str = "]", inner: str = "0") -> str:
    return open_ * depth + inner + close * depth


# Raw texts no JSON value dumps to: deep nesting (far past any recursion limit), numbers
# written out in full, integers as floats and floats as integers.
RAW_TEXTS = st.one_of(
    st.integers(min_value=1, max_value=100_000).map(_nested),
    st.integers(min_value=1, max_value=100_000).map(lambda n: '{"a": ' * n + "0" + "}" * n),
    st.integers(min_value=1, max_value=5000).map(lambda n: "9" * n),
    st.integers(min_value=1, max_value=5000).map(lambda n: "-" + "1" * n + ".5"),
    st.integers(min_value=300, max_value=5000).map(lambda n: f"1e{n}"),
    st.sampled_from(["NaN", "Infinity", "-Infinity", "5", "5.0", "5e0", "1E400", "-0", "1e-400"]),
    st.sampled_from(["", " ", "{", "[1,]", '{"a" 1}', "\ufeff{}", "nul", "[1e999999999]"]),
    st.binary(max_size=40).map(lambda b: b.decode("latin-1")),
)


_MARK = "\u0000HOSTILE\u0000"


@st.composite
def substituted(draw, make_doc):
    """The JSON text of ``make_doc()`` with one place replaced by a hostile value or a raw
    hostile text (deep nesting, a 400-digit number, ...)."""
    doc = make_doc()
    target, key = None, None
    node = doc
    # walk down from the top, stopping at a random depth: that value is replaced
    while isinstance(node, (dict, list)) and node and (key is None or draw(st.booleans())):
        target = node
        key = draw(st.sampled_from(list(node) if isinstance(node, dict) else range(len(node))))
        node = node[key]
    raw = draw(st.one_of(JSON_VALUES.map(_dumps), RAW_TEXTS.filter(lambda t: t.strip())))
    target[key] = _MARK
    return _dumps(doc).replace(json.dumps(_MARK), raw)


def _write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    path = tmp_path / name
    if isinstance(text, str):
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
    else:
        path.write_bytes(text)
    return path


def _loads_or_refuses(load, path):
    """``load(path)``: the object, or None when refused with an AuvExciteError (any other
    exception fails the test)."""
    try:
        return load(path)
    except AuvExciteError as exc:
        assert str(exc) and "\n" not in str(exc), repr(exc)
        return None


# --- profiles -----------------------------------------------------------------------------


def test_the_valid_documents_load(tmp_path):
    assert isinstance(load_profile(_write(tmp_path, "p.json", _dumps(_profile_doc()))), Profile)
    t, z = load_measurement(_write(tmp_path, "m.json", _dumps(_measurement_doc())), OUTPUTS)
    assert t.shape == (N,) and z.shape == (N, 2)
    assert isinstance(load_vehicle(_write(tmp_path, "v.toml", SHIPPED_TOML)), Vehicle)


@SETTINGS
@given(text=st.one_of(JSON_VALUES.map(_dumps), RAW_TEXTS))
def test_any_document_as_a_profile_loads_or_is_refused(tmp_path, text):
    _loads_or_refuses(load_profile, _write(tmp_path, "p.json", text))


@SETTINGS
@given(text=substituted(_profile_doc))
def test_a_profile_with_a_hostile_value_anywhere_loads_or_is_refused(tmp_path, text):
    prof = _loads_or_refuses(load_profile, _write(tmp_path, "p.json", text))
    if prof is not None:
        assert np.all(np.isfinite(prof.u)) and np.all(np.isfinite(prof.t))


@settings(SETTINGS, max_examples=25)
@given(text=substituted(_profile_doc))
def test_crlb_of_a_profile_with_a_hostile_value_is_a_result_or_exit_2(tmp_path, capsys, text):
    path = _write(tmp_path, "p.json", text)
    code = main(["crlb", str(path)])
    err = capsys.readouterr().err
    assert code in (0, 2)
    if code == 2:
        assert err.count("\n") == 1 and err.startswith("auv-excite crlb: "), err


def test_a_profile_built_in_code_with_nan_is_refused_where_it_is():
    doc = _profile_doc()
    u = np.array(doc["u"], dtype=float)
    u[2, 0] = np.nan
    with pytest.raises(ProfileError, match=r"u\[2\]\[0\].*not finite"):
        Profile(model="sway", vehicle="hydrolab300", sample_period=0.05, channels=("delta_r",),
                t=np.array(doc["t"]), u=u)  # fmt: skip


@pytest.mark.parametrize(
    "value, message",
    [
        (1e308, "Infinity"),  # t = 2e308 is written as Infinity, which is not JSON
        (1e300, "not finite"),  # a grid the simulation diverges on
        (1e4, "not finite"),
        (True, "sample_period must be a positive number"),
        ("0.05", "sample_period must be a positive number"),
        ([[[[0.05]]]], "sample_period must be a positive number"),
    ],
)
def test_a_sample_period_that_is_no_usable_time_step_is_exit_2(tmp_path, capsys, value, message):
    doc = _profile_doc()
    doc["sample_period"] = value
    if type(value) is float:
        doc["t"] = [value * i for i in range(N)]
    assert main(["crlb", str(_write(tmp_path, "p.json", _dumps(doc)))]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_a_million_samples_of_the_wrong_type_are_refused(tmp_path):
    doc = _profile_doc()
    doc["t"] = ["0"] * 10**6
    with pytest.raises(ProfileError, match="'t' must be a list of numbers"):
        load_profile(_write(tmp_path, "p.json", _dumps(doc)))


# --- vehicle files ------------------------------------------------------------------------

_TOML_LITERALS = st.one_of(
    st.integers(min_value=20, max_value=4300).map(lambda n: "9" * n),
    st.sampled_from([
        "inf", "-inf", "nan", "+nan", "1e400", "-1e400", "1e308", "-1.7976931348623157e308",
        "9223372036854775807", "-9223372036854775808", "0", "5", "5.0", "true", '"-4.18"',
        "1979-05-27T07:32:00Z", "07:32:00", "{}", "{ value = 1 }", "[]", '["x", 1]', "0x7fffffff",
        '"' + "x" * 100_000 + '"', "", "=", "[", "'''",
    ]),
    st.integers(min_value=1, max_value=100_000).map(lambda n: _nested(n, inner="1")),
    st.integers(min_value=1, max_value=2000).map(lambda n: "{ a = " * n + "1" + " }" * n),
    st.floats().map(repr),
    st.text(max_size=10).map(json.dumps),
)  # fmt: skip

# (line, start, end) of every value the substitution may replace: a parameter's value, the
# whole right-hand side of an assignment, or a whole line
_SLOTS = [
    (i, m.start(1), m.end(1))
    for i, line in enumerate(SHIPPED_TOML.splitlines())
    for m in (re.search(r"value = ([^,]+),", line), re.search(r"^[\w.]+ = (.*)$", line))
    if m
] + [(i, 0, len(line)) for i, line in enumerate(SHIPPED_TOML.splitlines()) if line]


@st.composite
def hostile_toml(draw):
    lines = SHIPPED_TOML.splitlines()
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        i, a, b = draw(st.sampled_from(_SLOTS))
        line = SHIPPED_TOML.splitlines()[i]
        lines[i] = line[:a] + draw(_TOML_LITERALS) + line[b:]
    return "\n".join(lines) + "\n"


@SETTINGS
@given(text=hostile_toml())
def test_a_vehicle_file_with_a_hostile_value_loads_or_is_refused(tmp_path, text):
    vehicle = _loads_or_refuses(load_vehicle, _write(tmp_path, "v.toml", text))
    if vehicle is not None:
        assert all(np.isfinite(p.value) for p in vehicle.parameters.values())


@settings(SETTINGS, max_examples=25)
@given(text=hostile_toml())
def test_crlb_with_a_hostile_vehicle_file_is_a_result_or_exit_2(tmp_path, capsys, text):
    _write(tmp_path, "v.toml", text)
    doc = _profile_doc()
    doc["vehicle"] = "v.toml"  # next to the profile
    path = _write(tmp_path, "p.json", _dumps(doc))
    code = main(["crlb", str(path)])
    err = capsys.readouterr().err
    assert code in (0, 2)
    if code == 2:
        assert err.count("\n") == 1 and err.startswith("auv-excite crlb: "), err


# --- measurement files --------------------------------------------------------------------


@SETTINGS
@given(text=st.one_of(substituted(_measurement_doc), JSON_VALUES.map(_dumps), RAW_TEXTS))
def test_a_measurement_json_with_a_hostile_value_loads_or_is_refused(tmp_path, text):
    got = _loads_or_refuses(
        lambda p: load_measurement(p, OUTPUTS), _write(tmp_path, "m.json", text)
    )
    if got is not None:
        t, z = got
        assert z.dtype == float and z.shape[1] == len(OUTPUTS) and np.all(np.isfinite(z))
        assert t is None or t.shape == (z.shape[0],)


_CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=1, max_value=5000).map(lambda n: "9" * n),
    st.sampled_from(["inf", "-inf", "nan", "NaN", "Infinity", "1e400", "", " ", "0x10", "1,2",
                     "true", "1_000", "١", "\u00a0", '"1"', "1e-400", "5", "5.0", "\r"]),
    st.text(max_size=5),
)  # fmt: skip


@st.composite
def hostile_csv(draw):
    header = draw(st.sampled_from(["t,v,vdot", "v,vdot", "t,v", "t,v,vdot,v", "", "t;v;vdot"]))
    rows = [[f"{0.05 * i!r}", f"{0.001 * i!r}", "0.01"] for i in range(N)]
    for _ in range(draw(st.integers(min_value=1, max_value=4))):
        i = draw(st.integers(min_value=0, max_value=N - 1))
        j = draw(st.integers(min_value=0, max_value=2))
        rows[i][j] = draw(_CELLS)
    return header + "\n" + "\n".join(",".join(r) for r in rows) + "\n"


@SETTINGS
@given(text=hostile_csv())
def test_a_measurement_csv_with_a_hostile_cell_loads_or_is_refused(tmp_path, text):
    got = _loads_or_refuses(lambda p: load_measurement(p, OUTPUTS), _write(tmp_path, "m.csv", text))
    if got is not None:
        assert np.all(np.isfinite(got[1]))


@pytest.mark.parametrize(
    "cell, message",
    [("9" * 400, r"row 3, column 'v' is inf"), ("inf", "is inf"), ("nan", "is nan")],
)
def test_a_csv_cell_that_is_no_finite_number_is_refused_where_it_is(tmp_path, cell, message):
    rows = [f"{0.05 * i},{0.001 * i},0.01" for i in range(N)]
    rows[1] = f"0.05,{cell},0.01"
    path = _write(tmp_path, "m.csv", "t,v,vdot\n" + "\n".join(rows) + "\n")
    with pytest.raises(AuvExciteError, match=message):
        load_measurement(path, OUTPUTS)


# --- the regressions, through the installed command ---------------------------------------


def _cli(*args, cwd):
    exe = Path(sys.executable).with_name("auv-excite")
    return subprocess.run(
        [str(exe), *args], capture_output=True, text=True, timeout=120, cwd=cwd, check=False
    )


@pytest.mark.parametrize(
    "name, text, message",
    [
        ("deep.json", _nested(100_000), "nested deeper than 64 levels"),
        ("digits.json", None, "integer of 400 digits"),
        ("vehicle.toml", None, "integer of 400 digits"),
    ],
)
def test_hostile_files_are_exit_2_with_one_line(tmp_path, name, text, message):
    if name == "digits.json":
        doc = _profile_doc()
        doc["sample_period"] = "SP"
        text = _dumps(doc).replace('"SP"', "1" + "0" * 399)
    elif name == "vehicle.toml":
        _write(tmp_path, name, SHIPPED_TOML.replace("value = -4.18", "value = " + "4" * 400))
        doc = _profile_doc()
        doc["vehicle"] = name
        name, text = "p.json", _dumps(doc)
    _write(tmp_path, name, text)
    res = _cli("crlb", name, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.startswith("auv-excite crlb: ") and message in res.stderr
    assert res.stdout == ""


# --- PSO checkpoints ----------------------------------------------------------------------


def _sphere(x):
    return np.sum(np.atleast_2d(x) ** 2, axis=-1)


@functools.cache
def _checkpoint() -> dict:
    """The arrays of a real checkpoint (2 dimensions, 6 particles), ``meta`` its JSON."""
    from auv_excite.design.pso import PSOOptions, minimize_pso

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "swarm.npz"
        minimize_pso(_sphere, [(-1, 1)] * 2, options=PSOOptions(particles=6, iterations=3),
                     rng=0, checkpoint=path)  # fmt: skip
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}


def _checkpoint_meta() -> dict:
    return json.loads(str(_checkpoint()["meta"]))


@settings(SETTINGS, max_examples=40)
@given(
    meta=substituted(_checkpoint_meta),
    key=st.sampled_from(["", "x", "v", "f", "checked", "hist_nfev", "lb"]),
)
def test_a_checkpoint_with_a_hostile_value_resumes_or_is_refused(tmp_path, meta, key):
    from auv_excite.design.pso import CheckpointError, ParticleSwarm, PSOOptions

    data = dict(_checkpoint(), meta=np.array(meta))
    if key:  # and one array of another shape
        data[key] = np.zeros((3, 3, 3))
    path = tmp_path / "ck.npz"
    np.savez(path, **data)
    try:
        ParticleSwarm.load(
            path, _sphere, [(-1, 1)] * 2, options=PSOOptions(particles=6, iterations=3)
        )
    except CheckpointError as exc:
        assert "\n" not in str(exc)


def test_the_real_checkpoint_resumes(tmp_path):
    from auv_excite.design.pso import ParticleSwarm, PSOOptions

    path = tmp_path / "ck.npz"
    np.savez(path, **_checkpoint())
    swarm = ParticleSwarm.load(
        path, _sphere, [(-1, 1)] * 2, options=PSOOptions(particles=6, iterations=3)
    )
    assert swarm.x.shape == (6, 2)
