"""Wire contract: keys, schemas, round trips, and refusal of anything malformed."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_excite import contract as c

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
        try:
            msg = c.decode(kind, payload)
        except c.ContractError as exc:
            assert exc.kind in {"utf8", "json", "schema", "size"}
        else:
            assert isinstance(msg, c.MESSAGE_TYPES[kind])
            assert c.decode(kind, c.encode(msg)) == msg
