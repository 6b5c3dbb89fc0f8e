"""Wire contract: keys, schemas, round trips, and refusal of anything malformed."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_excite.middleware import contract as c

NAMES = st.from_regex(r"\A[A-Za-z][A-Za-z0-9_]{0,10}\Z")
FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)
MAPS = st.dictionaries(NAMES, FINITE, max_size=6)
SEQ = st.integers(0, 2**63 - 1)


def test_keys_layout_and_kind_lookup():
    k = c.Keys("hydrolab300")
    assert k.cmd == "auv/hydrolab300/cmd"
    assert k.meas == "auv/hydrolab300/meas"
    assert k.node("sim") == "auv/hydrolab300/@node/sim"
    assert k.all == "auv/hydrolab300/*"
    assert k.kind_of("auv/hydrolab300/truth") == "truth"
    assert k.kind_of("auv/other/truth") is None
    assert k.kind_of("auv/hydrolab300/bogus") is None
    assert {k.kind_of(k.key(kind)) for kind in c.KINDS} == set(c.KINDS)


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "**", "x" * 65, 3])
def test_keys_refuse_bad_vehicle_names(bad):
    with pytest.raises(c.ContractError, match="vehicle name"):
        c.Keys(bad)


def test_every_kind_has_a_draft_2020_12_object_schema_with_seq_and_stamp():
    for kind in c.KINDS:
        s = c.schema_of(kind)
        assert s["$schema"].endswith("2020-12/schema")
        assert s["type"] == "object" and s["additionalProperties"] is False
        assert {"seq", "stamp_ns"} <= set(s["required"])
        assert json.loads(c.schema_json(kind)) == s


@given(seq=SEQ, stamp=SEQ, t=st.floats(0, 1e6), u=MAPS, neutral=st.booleans())
def test_command_round_trip(seq, stamp, t, u, neutral):
    m = c.Command(seq, stamp, "trial-1", t, u, neutral)
    assert c.decode("cmd", c.encode(m)) == m


@given(seq=SEQ, k=SEQ, t=st.floats(0, 1e6), y=MAPS, ua=MAPS, clipped=st.lists(NAMES, max_size=3))
def test_measurement_round_trip_is_exact(seq, k, t, y, ua, clipped):
    m = c.Measurement(seq, 5, "", k, t, 0.05, y, ua, clipped, 3, 4, 5)
    back = c.decode("meas", c.encode(m))
    assert back == m  # floats survive JSON exactly (repr round trip)


def test_truth_theta_optional_and_estimate_inf_as_null():
    tr = c.Truth(0, 1, "a", 0, 0.0, {"v": 0.0}, {"v": 0.0})
    assert "theta" not in json.loads(c.encode(tr))
    tr2 = c.Truth(1, 1, "a", 0, 0.0, {"v": 0.0}, {"v": 0.0}, {"Yv": -1936.0}, {"v": 1e-3})
    assert c.decode("truth", c.encode(tr2)) == tr2
    e = c.Estimate(
        0, 1, "a", True, 0.0, 60.0, 1200, [c.ParameterEstimate("Yv", -1.0, math.inf)], True
    )
    doc = json.loads(c.encode(e))
    assert doc["parameters"][0] == {"name": "Yv", "estimate": -1.0, "crlb_std": None}
    assert c.decode("estimate", c.encode(e)).parameters[0].crlb_std == math.inf


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xff\xfe", "utf8"),
        (b"{", "json"),
        (b"NaN", "json"),
        (b'{"seq": Infinity}', "json"),
        (b"[" * 100000 + b"]" * 100000, "json"),
        (b"[]", "schema"),
        (b'{"seq": 0, "stamp_ns": 0, "trial_id": "", "t": 0, "u": {}, "extra": 1}', "schema"),
        (b'{"seq": -1, "stamp_ns": 0, "trial_id": "", "t": 0, "u": {}}', "schema"),
        (b'{"seq": true, "stamp_ns": 0, "trial_id": "", "t": 0, "u": {}}', "schema"),
        (b'{"seq": 0, "stamp_ns": 0, "trial_id": "", "t": 1e400, "u": {}}', "schema"),
        (b'{"seq": 0, "stamp_ns": 0, "trial_id": "", "t": 0, "u": {"a": "1"}}', "schema"),
        (b'{"seq": 0, "stamp_ns": 0, "trial_id": "", "t": 0, "u": {"1a": 1}}', "schema"),
        (b'{"seq": 0, "stamp_ns": 0, "trial_id": "", "t": 0}', "schema"),
        (b" " * (c.MAX_PAYLOAD_BYTES + 1), "size"),
    ],
)
def test_decode_refuses_with_the_failed_check(payload, reason):
    with pytest.raises(c.ContractError) as err:
        c.decode("cmd", payload)
    assert err.value.kind == reason


def test_encode_refuses_what_it_could_not_decode():
    with pytest.raises(c.ContractError, match="not finite"):
        c.encode(c.Command(0, 0, "", 0.0, {"delta_r": math.nan}))
    with pytest.raises(c.ContractError, match="not one of"):
        c.encode(c.Trial(0, 0, "x", "paused"))
    with pytest.raises(c.ContractError, match="not a contract message"):
        c.encode({"seq": 0})


def test_validator_subset_semantics():
    s = {"type": ["number", "null"], "minimum": 0}
    c.validate(None, s)
    c.validate(1, s)
    with pytest.raises(c.ContractError, match="minimum"):
        c.validate(-1, s)
    with pytest.raises(c.ContractError, match="expected number or null"):
        c.validate(True, s)  # booleans are not numbers in JSON Schema
    with pytest.raises(c.ContractError, match=r"\$\.a\[1\]"):
        c.validate({"a": [1, "x"]}, {"properties": {"a": {"items": {"type": "integer"}}}})


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(c.KINDS), doc=JSON_VALUES, junk=st.binary(max_size=64))
def test_fuzzed_payloads_either_decode_or_raise_contract_error(kind, doc, junk):
    for payload in (json.dumps(doc).encode(), junk, json.dumps(doc).encode()[:-1]):
        _decodes_or_is_refused(kind, payload)


def _decodes_or_is_refused(kind: str, payload: bytes) -> None:
    """A message of ``kind`` that round-trips, or a ContractError of a documented kind."""
    try:
        msg = c.decode(kind, payload)
    except c.ContractError as exc:
        assert exc.kind in {"utf8", "json", "schema", "size"}
    else:
        assert isinstance(msg, c.MESSAGE_TYPES[kind])
        assert c.decode(kind, c.encode(msg)) == msg  # what is accepted round-trips


def _valid(kind: str) -> dict:
    """A valid document of ``kind`` with every optional field present."""
    base = {"seq": 3, "stamp_ns": 10**18, "trial_id": "t1"}
    docs = {
        "cmd": {"t": 1.5, "u": {"delta_r": 0.1}, "neutral": False},
        "meas": {"k": 4, "t": 0.2, "dt": 0.05, "y": {"v": 0.01}, "u_applied": {"delta_r": 0.1},
                 "clipped": ["delta_r"], "cmd_seq": 2, "cmd_stamp_ns": 5, "cmd_recv_ns": 6},
        "truth": {"k": 4, "t": 0.2, "x": {"v": 0.0}, "y": {"v": 0.0}, "theta": {"Yv": -1.0},
                  "sigma": {"v": 0.1}},
        "trial": {"event": "start", "profile_name": "p", "model": "sway", "channels": ["a"],
                  "identified": ["Yv"], "sample_period": 0.05, "duration": 1.0, "lead": 0.25,
                  "rate_factor": 1.0, "n_commands": 20, "design": {"seed": 1}},
        "estimate": {"final": True, "t_start": 0.0, "t_end": 1.0, "n_samples": 20,
                     "parameters": [{"name": "Yv", "estimate": -1.0, "crlb_std": 0.1}],
                     "converged": True, "message": "", "source": "live"},
        "errors": {"node": "n", "key": "k", "reason": "json", "detail": "d",
                   "payload_b64": "", "payload_len": 0},
    }  # fmt: skip
    doc = {**base, **docs[kind]}
    if kind == "errors":
        del doc["trial_id"]
    return doc


def _paths(doc, prefix=()):
    """Every (path) to a value in ``doc`` (dict keys and list indices)."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


def _put(doc, path, value):
    if not path:
        return value
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return doc


HOSTILE = st.one_of(
    st.integers(min_value=2**63, max_value=10**400).map(lambda n: ("raw", str(n))),
    st.integers(min_value=-(10**400), max_value=-(2**63) - 1).map(lambda n: ("raw", str(n))),
    st.sampled_from(["1e400", "-1e400", "NaN", "Infinity", "-Infinity", "1e-400"]).map(
        lambda s: ("raw", s)
    ),
    st.integers(1, 100_000).map(lambda n: ("raw", "[" * n + "]" * n)),
    st.integers(1, 5000).map(lambda n: ("raw", '{"a":' * n + "1" + "}" * n)),
    st.integers(0, 2**63 - 1).map(lambda n: ("raw", f"{n}.0")),  # integers written as floats
    st.floats(allow_nan=False, allow_infinity=False).map(lambda f: ("value", f)),
    st.integers(-(2**63), 2**63 - 1).map(lambda n: ("value", n)),  # floats written as ints
    st.text(min_size=0, max_size=40).map(lambda t: ("value", t)),
    st.integers(10_000, 5_000_000).map(lambda n: ("value", "x" * n)),  # huge strings
    st.sampled_from([None, True, [], {}, [1, 2], {"a": None}]).map(lambda v: ("value", v)),
)


@settings(max_examples=600, deadline=None)
@given(kind=st.sampled_from(c.KINDS), data=st.data(), hostile=HOSTILE)
def test_hostile_json_on_every_key_decodes_or_is_refused_never_raises(kind, data, hostile):
    """Big integers, deep nesting, huge strings, NaN, floats as integers and integers as
    floats, at any place of a valid message of every kind: ContractError or a message."""
    doc = _valid(kind)
    path = data.draw(st.sampled_from(list(_paths(doc))))
    how, value = hostile
    if how == "value":
        payload = json.dumps(_put(doc, path, value)).encode()
    else:
        marker = "__HOSTILE__"
        payload = json.dumps(_put(doc, path, marker)).replace(f'"{marker}"', value).encode()
    _decodes_or_is_refused(kind, payload)


def test_an_integer_written_as_a_float_is_an_integer_as_in_json_schema_2020_12():
    doc = _valid("meas")
    doc["seq"], doc["k"] = 7.0, 4.0
    msg = c.decode("meas", json.dumps(doc).encode())
    assert msg.seq == 7 and isinstance(msg.seq, int) and msg.k == 4 and isinstance(msg.k, int)
    doc["seq"] = 7.5
    with pytest.raises(c.ContractError, match="expected integer"):
        c.decode("meas", json.dumps(doc).encode())
    big = json.dumps(_valid("cmd")).replace('"seq": 3', '"seq": ' + "9" * 400).encode()
    with pytest.raises(c.ContractError) as err:
        c.decode("cmd", big)
    assert err.value.kind == "schema" and "400 digits" in str(err.value)
